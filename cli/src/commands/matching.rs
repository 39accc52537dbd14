//! `gluemap match --database DB`: candidate pairs, SIFT matching and geometric verification into
//! the COLMAP database's `matches` and `two_view_geometries` tables (as pycolmap 4.2.1's
//! `match_exhaustive` / `match_sequential` write them).
//!
//! * Pairs come from a retriever plugin (`--pairs exhaustive | sequential | retrieval`).
//! * Descriptors are prepared once per image ([`PreparedDescriptors`]) and matched with COLMAP's
//!   `SiftMatchingOptions` defaults (ratio 0.8, distance 0.7, cross check, ≤ 32768 matches).
//! * Verification: [`estimate_two_view_geometry`] with pycolmap's `TwoViewGeometryOptions()`
//!   defaults plus gluemap's robust polish of the stored `F` / `E` (`--no-polish`: COLMAP's models
//!   exactly), and the two images' cameras from the database; RANSAC is seeded per pair with
//!   `seed ⊕ pair_id`, so results do not depend on the thread schedule.
//! * Like COLMAP, every processed pair gets a `matches` row and a `two_view_geometries` row
//!   (possibly empty, `DEGENERATE`). Pairs that already have both rows are skipped (resumable);
//!   a pair with matches but no geometry is verified from its stored matches. Rows are written
//!   in one transaction per batch of pairs.

use std::collections::{BTreeSet, HashMap};
use std::path::PathBuf;
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use clap::{Args, ValueEnum};
use gluemap_core::geometry::two_view::{estimate_two_view_geometry, TwoViewGeometryOptions};
use gluemap_core::matching::{match_descriptors, PreparedDescriptors, SiftMatchingOptions};
use gluemap_core::pipeline::stages::{Features, ImagePair, Keypoint, RetrievalInput, Retriever};
use gluemap_core::scene::{Camera, CameraId, ImageId};
use gluemap_interop::database::{pair_id_from_image_ids, Database, ImageRow, Keypoints, Matches, TwoViewGeometry};
use nalgebra::Vector2;
use rayon::prelude::*;

use crate::exit::{CliError, InputContext};

#[derive(Args, Debug)]
pub struct MatchArgs {
    /// COLMAP database with features (from `gluemap features` or COLMAP).
    #[arg(long, value_name = "DB")]
    database: PathBuf,
    /// How candidate pairs are chosen.
    #[arg(long, value_enum, default_value_t = PairMode::Exhaustive)]
    pairs: PairMode,
    /// Sequential: each image is paired with the next `overlap` images (by name order).
    #[arg(long, default_value_t = 10)]
    overlap: usize,
    /// Retrieval (exhaustive up to 100 images, VLAD kNN above): neighbours per image.
    #[arg(long, default_value_t = 100)]
    num_neighbors: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Seed of every random choice (RANSAC sampling, retrieval vocabulary).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Store the LO-RANSAC F and E exactly as COLMAP does, without gluemap's robust polish
    /// (Cauchy IRLS on the Sampson errors, core/src/geometry/epipolar_polish.rs).
    #[arg(long)]
    no_polish: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PairMode {
    Exhaustive,
    Sequential,
    Retrieval,
}

/// One image as the matcher sees it.
struct ImageData {
    row: ImageRow,
    points: Vec<Vector2<f64>>,
    prepared: Option<PreparedDescriptors>,
}

/// The result of one pair, ready to be written.
struct PairResult {
    pair: ImagePair,
    /// None when the stored matches were reused.
    matches: Option<Matches>,
    geometry: TwoViewGeometry,
}

/// COLMAP's `FeatureKeypoint::ComputeScale` / `ComputeOrientation` of a keypoint row.
fn keypoint_of_row(row: &[f32]) -> Keypoint {
    let xy = Vector2::new(row[0], row[1]);
    match row.len() {
        6 => {
            let (a11, a12, a21, a22) = (row[2], row[3], row[4], row[5]);
            let scale = 0.5 * ((a11 * a11 + a21 * a21).sqrt() + (a12 * a12 + a22 * a22).sqrt());
            Keypoint { xy, scale, orientation: a21.atan2(a11) }
        }
        4 => Keypoint { xy, scale: row[2], orientation: row[3] },
        _ => Keypoint { xy, scale: 1.0, orientation: 0.0 },
    }
}

fn features_of(keypoints: &Keypoints, descriptors: Vec<u8>, dim: usize) -> Features {
    let kps = (0..keypoints.rows).filter_map(|i| keypoints.row(i)).map(keypoint_of_row).collect();
    Features { keypoints: kps, descriptor_dim: dim, descriptors }
}

fn make_retriever(args: &MatchArgs) -> Result<Box<dyn Retriever>, CliError> {
    Ok(match args.pairs {
        PairMode::Exhaustive => Box::new(gluemap_retrieval::Exhaustive),
        PairMode::Sequential => {
            if args.overlap == 0 {
                return Err(CliError::usage("--overlap must be at least 1"));
            }
            Box::new(gluemap_retrieval::Sequential { overlap: args.overlap, ..Default::default() })
        }
        PairMode::Retrieval => {
            if args.num_neighbors == 0 {
                return Err(CliError::usage("--num-neighbors must be at least 1"));
            }
            Box::new(gluemap_retrieval::Auto {
                vlad: gluemap_retrieval::Vlad {
                    num_neighbors: args.num_neighbors,
                    seed: args.seed,
                    ..Default::default()
                },
                ..Default::default()
            })
        }
    })
}

/// Converts H2's geometry into the database row (cameras are not stored, as pycolmap does not).
fn geometry_row(g: gluemap_core::geometry::two_view::TwoViewGeometry) -> TwoViewGeometry {
    let mut row = TwoViewGeometry::new(g.config, Matches(g.inlier_matches));
    row.f = g.f;
    row.e = g.e;
    row.h = g.h;
    row.cam2_from_cam1 = g.cam2_from_cam1;
    row
}

pub fn run(args: MatchArgs) -> Result<(), CliError> {
    let start = Instant::now();
    if !args.database.is_file() {
        return Err(CliError::input(anyhow::anyhow!("--database {}: no such file", args.database.display())));
    }
    let db = Database::open(&args.database).bad_input()?;
    if !db.schema().is_current() {
        return Err(CliError::input(anyhow::anyhow!(
            "{}: the database has the {} schema; convert it first with `gluemap db import`",
            args.database.display(),
            db.version()
        )));
    }
    let retriever = make_retriever(&args)?;
    let threads =
        args.threads.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).max(1);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().failed()?;

    // Images with keypoints and descriptors, in id order.
    let cameras: HashMap<CameraId, Camera> =
        db.read_all_cameras().bad_input()?.into_iter().map(|c| (c.camera_id, c)).collect();
    let mut rows = db.read_all_images().bad_input()?;
    rows.sort_by_key(|r| r.image_id);
    let mut features: Vec<(ImageRow, Features)> = Vec::new();
    for row in rows {
        let (Some(kp), Some(desc)) =
            (db.read_keypoints(row.image_id).bad_input()?, db.read_descriptors(row.image_id).bad_input()?)
        else {
            tracing::warn!("image {} ({}) has no keypoints or descriptors; not matched", row.image_id, row.name);
            continue;
        };
        if desc.rows != kp.rows {
            return Err(CliError::input(anyhow::anyhow!(
                "{}: image {} has {} keypoints but {} descriptors",
                args.database.display(),
                row.name,
                kp.rows,
                desc.rows
            )));
        }
        if !cameras.contains_key(&row.camera_id) {
            return Err(CliError::input(anyhow::anyhow!(
                "{}: image {} has no camera {}",
                args.database.display(),
                row.name,
                row.camera_id
            )));
        }
        let dim = desc.cols;
        features.push((row, features_of(&kp, desc.data, dim)));
    }
    if features.len() < 2 {
        return Err(CliError::input(anyhow::anyhow!(
            "{}: {} image(s) with features; matching needs at least 2 (run `gluemap features` first)",
            args.database.display(),
            features.len()
        )));
    }
    let inputs: Vec<RetrievalInput<'_>> = features
        .iter()
        .map(|(row, f)| RetrievalInput { image_id: row.image_id, name: &row.name, features: f })
        .collect();
    let candidates: BTreeSet<ImagePair> = pool
        .install(|| retriever.candidate_pairs(&inputs))
        .failed()?
        .into_iter()
        .filter(|p| p.first != p.second)
        .collect();

    // Resume: skip pairs with both rows; reuse stored matches of pairs without a geometry.
    let have_geometry: BTreeSet<u64> = db.read_two_view_geometry_stats().failed()?.keys().copied().collect();
    let mut todo: Vec<(ImagePair, Option<Matches>)> = Vec::new();
    let mut skipped = 0usize;
    for pair in candidates {
        let pid = pair_id_from_image_ids(pair.first, pair.second);
        if have_geometry.contains(&pid) {
            skipped += 1;
            continue;
        }
        todo.push((pair, db.read_matches(pair.first, pair.second).failed()?));
    }

    // Prepare descriptors once per image that takes part in a pair.
    let needed: BTreeSet<ImageId> = todo.iter().flat_map(|(p, _)| [p.first, p.second]).collect();
    let images: HashMap<ImageId, ImageData> = pool
        .install(|| {
            features
                .par_iter()
                .filter(|(row, _)| needed.contains(&row.image_id))
                .map(|(row, f)| {
                    let points = f.keypoints.iter().map(|k| Vector2::new(k.xy.x as f64, k.xy.y as f64)).collect();
                    let prepared = PreparedDescriptors::new(&f.descriptors, f.descriptor_dim)
                        .map_err(|e| (row.name.clone(), e.to_string()));
                    (row.clone(), points, prepared)
                })
                .collect::<Vec<_>>()
        })
        .into_iter()
        .map(|(row, points, prepared)| match prepared {
            Ok(p) => Ok((row.image_id, ImageData { row, points, prepared: Some(p) })),
            Err((name, e)) => Err(CliError::input(anyhow::anyhow!("{}: image {name}: {e}", args.database.display()))),
        })
        .collect::<Result<_, _>>()?;
    drop(inputs);
    drop(features);

    let match_options = SiftMatchingOptions::default();
    let mut base_geometry = TwoViewGeometryOptions::default();
    if args.no_polish {
        base_geometry.polish = None;
    }
    let progress = indicatif::ProgressBar::new(todo.len() as u64);
    progress.set_style(
        indicatif::ProgressStyle::with_template("match {bar:30} {pos}/{len} pairs, {elapsed} (eta {eta})")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let process = |pair: &ImagePair, stored: &Option<Matches>| -> PairResult {
        let (a, b) = (&images[&pair.first], &images[&pair.second]);
        let matches = match stored {
            Some(m) => m.0.clone(),
            None => match (&a.prepared, &b.prepared) {
                (Some(pa), Some(pb)) => match_descriptors(pa, pb, &match_options),
                _ => Vec::new(),
            },
        };
        let mut options = base_geometry.clone();
        options.ransac.random_seed = args.seed ^ pair_id_from_image_ids(pair.first, pair.second);
        let g = estimate_two_view_geometry(
            &cameras[&a.row.camera_id],
            &a.points,
            &cameras[&b.row.camera_id],
            &b.points,
            &matches,
            &options,
        );
        PairResult {
            pair: *pair,
            matches: if stored.is_some() { None } else { Some(Matches(matches)) },
            geometry: geometry_row(g),
        }
    };

    let batch = (16 * threads).max(16);
    let mut num_verified = 0usize;
    let mut num_inliers = 0usize;
    std::thread::scope(|scope| -> Result<(), CliError> {
        let (tx, rx) = sync_channel::<Vec<PairResult>>(1);
        let todo_ref = &todo;
        let pool_ref = &pool;
        let process_ref = &process;
        scope.spawn(move || {
            for part in todo_ref.chunks(batch) {
                let results: Vec<PairResult> =
                    pool_ref.install(|| part.par_iter().with_max_len(1).map(|(p, m)| process_ref(p, m)).collect());
                if tx.send(results).is_err() {
                    return;
                }
            }
        });
        for results in rx.iter() {
            db.transaction(|db| {
                for r in &results {
                    if let Some(m) = &r.matches {
                        db.write_matches(r.pair.first, r.pair.second, m)?;
                    }
                    db.write_two_view_geometry(r.pair.first, r.pair.second, &r.geometry)?;
                }
                Ok(())
            })
            .failed()?;
            for r in &results {
                if !r.geometry.inlier_matches.is_empty() {
                    num_verified += 1;
                    num_inliers += r.geometry.inlier_matches.len();
                }
            }
            progress.inc(results.len() as u64);
        }
        Ok(())
    })?;
    progress.finish_and_clear();
    db.close().failed()?;
    tracing::info!(
        "match: {} pairs processed ({num_verified} verified, {num_inliers} inlier matches), {skipped} already in the database; {:.1} s",
        todo.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_and_orientation_from_affine_rows() {
        let row = crate::commands::features::affine_row(3.0, 4.0, 2.5, 0.7);
        let k = keypoint_of_row(&row);
        assert_eq!((k.xy.x, k.xy.y), (3.0, 4.0));
        assert!((k.scale - 2.5).abs() < 1e-5 && (k.orientation - 0.7).abs() < 1e-5);
    }
}
