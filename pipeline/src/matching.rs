//! Stage `matching`: SIFT matching and geometric verification of candidate pairs into the
//! COLMAP database's `matches` and `two_view_geometries` tables, as pycolmap 4.2.1's
//! `match_exhaustive` writes them (`gluemap match` is a thin wrapper).
//!
//! * Descriptors are matched with COLMAP's `SiftMatchingOptions` (ratio 0.8, distance 0.7,
//!   cross check, ≤ 32768 matches), verified by [`estimate_two_view_geometry`] with pycolmap's
//!   `TwoViewGeometryOptions()` plus gluemap's robust polish (unless disabled) and the images'
//!   cameras from the database. The relative pose `cam2_from_cam1` is stored for every valid
//!   pair (the stars are built from it). RANSAC is seeded per pair with `seed ⊕ pair_id`, so
//!   results do not depend on the thread schedule.
//! * Like COLMAP, every processed pair gets a `matches` row and a `two_view_geometries` row
//!   (possibly empty, `DEGENERATE`). Pairs with both rows are skipped (resumable); a pair with
//!   matches but no geometry is verified from its stored matches. Rows are written in one
//!   transaction per batch of pairs.
//! * **Bounded memory**: images are cut into blocks of [`MatchingOptions::block_size`]; the
//!   pairs are processed block pair by block pair, and only the prepared descriptors of the two
//!   blocks are held in memory — never every image's at once (COLMAP's `FeatureMatcherCache`
//!   does the same with an LRU cache).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::mpsc::sync_channel;

use gluemap_core::geometry::two_view::{estimate_two_view_geometry, TwoViewGeometryOptions};
use gluemap_core::matching::{
    match_descriptors, match_indexed, Codebook, IndexedDescriptors, IvfOptions, PreparedDescriptors,
    SiftMatchingOptions,
};
use gluemap_core::pipeline::stages::{Features, ImagePair, Keypoint, RetrievalInput, Retriever};
use gluemap_core::scene::{Camera, CameraId, ImageId};
use gluemap_interop::database::{
    pair_id_from_image_ids, Database, DescriptorType, ImageRow, Keypoints, Matches, TwoViewGeometry,
};
use nalgebra::Vector2;
use rayon::prelude::*;

use crate::error::{PipelineError, ResultExt};
use crate::progress::Progress;

const STAGE: &str = "matching";

#[derive(Debug, Clone)]
pub struct MatchingOptions {
    pub matching: SiftMatchingOptions,
    pub geometry: TwoViewGeometryOptions,
    /// Seed of the verification RANSAC (`seed ⊕ pair_id` per pair).
    pub seed: u64,
    /// Images per block of the bounded-memory schedule.
    pub block_size: usize,
    /// Which descriptor pairs are compared.
    pub search: DescriptorSearch,
}

impl Default for MatchingOptions {
    fn default() -> Self {
        let geometry = TwoViewGeometryOptions { compute_relative_pose: true, ..TwoViewGeometryOptions::default() };
        Self {
            matching: SiftMatchingOptions::default(),
            geometry,
            seed: 0,
            block_size: 200,
            search: DescriptorSearch::Exact,
        }
    }
}

/// `[matching] search`: every descriptor pair, or the candidates of an inverted file.
#[derive(Debug, Clone, PartialEq)]
pub enum DescriptorSearch {
    /// COLMAP's brute-force matcher, bit for bit (`match_descriptors`).
    Exact,
    /// Inverted-file candidates (`match_indexed`), one codebook per run seeded by `seed`.
    Ivf(IvfOptions),
}

impl DescriptorSearch {
    /// From `[matching] search`, `ivf_list_size` and `ivf_num_probes`.
    pub fn from_config(search: &str, list_size: u32, num_probes: u32) -> Result<Self, String> {
        match search {
            "exact" => Ok(DescriptorSearch::Exact),
            "ivf" => {
                if list_size == 0 {
                    return Err("ivf_list_size must be at least 1".into());
                }
                if num_probes == 0 || num_probes as usize > gluemap_core::matching::ivf::MAX_PROBES {
                    return Err(format!(
                        "ivf_num_probes = {num_probes}: must be 1 to {}",
                        gluemap_core::matching::ivf::MAX_PROBES
                    ));
                }
                Ok(DescriptorSearch::Ivf(IvfOptions {
                    list_size: list_size as usize,
                    num_probes: num_probes as usize,
                    ..IvfOptions::default()
                }))
            }
            other => Err(format!("search = \"{other}\": known values are exact, ivf")),
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct MatchingSummary {
    /// The descriptor kernel that ran (`Kernel::detect`: AMX, AVX-512 VNNI, AVX2 or scalar).
    pub kernel: String,
    /// The descriptor search: `exact`, or `ivf (L lists, P probes)`.
    pub search: String,
    pub num_candidates: usize,
    pub processed: usize,
    pub already_in_database: usize,
    pub verified: usize,
    pub inlier_matches: usize,
}

/// COLMAP's `FeatureKeypoint::ComputeScale` / `ComputeOrientation` of a keypoint row.
pub fn keypoint_of_row(row: &[f32]) -> Keypoint {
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

/// Keypoint positions of a keypoint blob (COLMAP pixels).
pub fn keypoint_positions(keypoints: &Keypoints) -> Vec<Vector2<f64>> {
    (0..keypoints.rows).filter_map(|i| keypoints.row(i)).map(|r| Vector2::new(r[0] as f64, r[1] as f64)).collect()
}

/// The images of the database that have keypoints and descriptors (id order), checked.
pub fn images_with_features(db: &Database) -> Result<Vec<ImageRow>, PipelineError> {
    let cameras: BTreeSet<CameraId> = db.read_all_cameras().bad_input()?.into_iter().map(|c| c.camera_id).collect();
    let mut rows = db.read_all_images().bad_input()?;
    rows.sort_by_key(|r| r.image_id);
    let mut out = Vec::with_capacity(rows.len());
    for row in rows {
        if !cameras.contains(&row.camera_id) {
            return Err(PipelineError::bad(format!(
                "{}: image {} has no camera {}",
                db.path().display(),
                row.name,
                row.camera_id
            )));
        }
        if db.num_keypoints_for_image(row.image_id).bad_input()?.is_some() {
            out.push(row);
        } else {
            tracing::warn!("image {} ({}) has no keypoints; not matched", row.image_id, row.name);
        }
    }
    Ok(out)
}

/// The features of one image as the matcher and the retrievers see them; checks that the
/// descriptors are SIFT-like `u8` rows, one per keypoint.
pub fn read_features(db: &Database, row: &ImageRow) -> Result<Features, PipelineError> {
    let (Some(kp), Some(desc)) =
        (db.read_keypoints(row.image_id).bad_input()?, db.read_descriptors(row.image_id).bad_input()?)
    else {
        return Err(PipelineError::bad(format!(
            "{}: image {} has no keypoints or descriptors",
            db.path().display(),
            row.name
        )));
    };
    if desc.rows != kp.rows {
        return Err(PipelineError::bad(format!(
            "{}: image {} has {} keypoints but {} descriptors",
            db.path().display(),
            row.name,
            kp.rows,
            desc.rows
        )));
    }
    // COLMAP 4 databases may hold learned descriptors (ALIKED, LoMa: float rows) that the SIFT
    // matcher would misread as bytes.
    match DescriptorType::from_i32(desc.type_) {
        Some(DescriptorType::Sift) | Some(DescriptorType::Undefined) => {}
        other => {
            let what = other.map_or_else(|| format!("unknown type {}", desc.type_), |t| format!("{t:?}"));
            return Err(PipelineError::bad(format!(
                "{}: image {} has {what} descriptors (descriptors.type = {}); gluemap matches SIFT descriptors only: extract SIFT features into a new database (gluemap features) or match this one with COLMAP",
                db.path().display(),
                row.name,
                desc.type_
            )));
        }
    }
    let keypoints = (0..kp.rows).filter_map(|i| kp.row(i)).map(keypoint_of_row).collect();
    Ok(Features { keypoints, descriptor_dim: desc.cols, descriptors: desc.data })
}

/// The candidate pairs of the database's images from `retriever` (each image's features read
/// once), united with `sequential`'s window pairs when given; canonical, without self-pairs.
pub fn candidate_pairs(
    db: &Database,
    retriever: &dyn Retriever,
    sequential: Option<&dyn Retriever>,
) -> Result<BTreeSet<ImagePair>, PipelineError> {
    let rows = images_with_features(db)?;
    if rows.len() < 2 {
        return Err(PipelineError::bad(format!(
            "{}: {} image(s) with features; matching needs at least 2",
            db.path().display(),
            rows.len()
        )));
    }
    let features: Vec<Features> = rows.iter().map(|r| read_features(db, r)).collect::<Result<_, _>>()?;
    let inputs: Vec<RetrievalInput<'_>> = rows
        .iter()
        .zip(&features)
        .map(|(r, f)| RetrievalInput { image_id: r.image_id, name: &r.name, features: f })
        .collect();
    let mut out: BTreeSet<ImagePair> =
        retriever.candidate_pairs(&inputs).failed_in(STAGE)?.into_iter().filter(|p| p.first != p.second).collect();
    if let Some(seq) = sequential {
        out.extend(seq.candidate_pairs(&inputs).failed_in(STAGE)?.into_iter().filter(|p| p.first != p.second));
    }
    Ok(out)
}

/// One image as the matcher holds it.
struct MatchImage {
    camera_id: CameraId,
    points: Vec<Vector2<f64>>,
    descriptors: SearchableDescriptors,
}

/// An image's descriptors prepared for the run's [`DescriptorSearch`].
enum SearchableDescriptors {
    Exact(PreparedDescriptors),
    Ivf(IndexedDescriptors),
}

impl SearchableDescriptors {
    fn new(f: &Features, codebook: Option<&(Codebook, usize)>) -> Result<Self, String> {
        match codebook {
            None => PreparedDescriptors::new(&f.descriptors, f.descriptor_dim).map(Self::Exact),
            Some((book, probes)) => {
                IndexedDescriptors::new(&f.descriptors, f.descriptor_dim, book, *probes).map(Self::Ivf)
            }
        }
        .map_err(|e| e.to_string())
    }

    fn match_with(&self, other: &Self, options: &SiftMatchingOptions) -> Vec<[u32; 2]> {
        match (self, other) {
            (Self::Exact(a), Self::Exact(b)) => match_descriptors(a, b, options),
            (Self::Ivf(a), Self::Ivf(b)) => match_indexed(a, b, options),
            _ => unreachable!("one search per run"),
        }
    }
}

/// Most images whose descriptors are read to train the codebook (evenly spaced by id).
const CODEBOOK_MAX_IMAGES: usize = 256;

/// The run's inverted-file codebook (`ivf`): lists from the mean descriptor count of all
/// images, trained on descriptors drawn evenly from up to [`CODEBOOK_MAX_IMAGES`] images
/// (`Codebook::train_on_images`), seeded with `seed`. None when no image has descriptors.
fn train_codebook(
    db: &Database,
    rows: &BTreeMap<ImageId, ImageRow>,
    ivf: &IvfOptions,
    seed: u64,
) -> Result<Option<Codebook>, PipelineError> {
    let mut total = 0u64;
    for id in rows.keys() {
        total += db.num_keypoints_for_image(*id).bad_input()?.unwrap_or(0);
    }
    if total == 0 {
        return Ok(None);
    }
    let step = rows.len().div_ceil(CODEBOOK_MAX_IMAGES).max(1);
    let features: Vec<Features> =
        rows.values().step_by(step).map(|row| read_features(db, row)).collect::<Result<_, _>>()?;
    let dim = features.iter().map(|f| f.descriptor_dim).find(|&d| d > 0).unwrap_or(0);
    let images: Vec<&[u8]> =
        features.iter().filter(|f| f.descriptor_dim == dim).map(|f| f.descriptors.as_slice()).collect();
    let book = Codebook::train_on_images(&images, dim, total as f64 / rows.len() as f64, ivf, seed)
        .map_err(|e| PipelineError::bad(format!("{}: descriptor codebook: {e}", db.path().display())))?;
    Ok(Some(book))
}

/// The result of one pair, ready to be written.
struct PairResult {
    pair: ImagePair,
    /// None when the stored matches were reused.
    matches: Option<Matches>,
    geometry: TwoViewGeometry,
}

/// Converts the estimated geometry into the database row (cameras are not stored, as pycolmap
/// does not).
fn geometry_row(g: gluemap_core::geometry::two_view::TwoViewGeometry) -> TwoViewGeometry {
    let mut row = TwoViewGeometry::new(g.config, Matches(g.inlier_matches));
    row.f = g.f;
    row.e = g.e;
    row.h = g.h;
    row.cam2_from_cam1 = g.cam2_from_cam1;
    row
}

/// Matches and verifies the `candidates` not yet in the database (see the module documentation),
/// on the current rayon pool.
pub fn match_and_verify(
    db: &Database,
    candidates: &BTreeSet<ImagePair>,
    options: &MatchingOptions,
    progress: &Progress,
) -> Result<MatchingSummary, PipelineError> {
    options.geometry.validate().map_err(PipelineError::bad)?;
    let cameras: HashMap<CameraId, Camera> =
        db.read_all_cameras().bad_input()?.into_iter().map(|c| (c.camera_id, c)).collect();
    let rows: BTreeMap<ImageId, ImageRow> = images_with_features(db)?.into_iter().map(|r| (r.image_id, r)).collect();
    let kernel = gluemap_core::matching::Kernel::detect();
    let mut summary = MatchingSummary {
        kernel: format!("{kernel:?}"),
        search: "exact".into(),
        num_candidates: candidates.len(),
        ..Default::default()
    };

    // Resume: skip pairs with both rows; reuse stored matches of pairs without a geometry.
    let have_geometry: BTreeSet<u64> = db.read_two_view_geometry_stats().failed_in(STAGE)?.keys().copied().collect();
    let mut todo: Vec<(ImagePair, Option<Matches>)> = Vec::new();
    for &pair in candidates {
        if pair.first == pair.second || !rows.contains_key(&pair.first) || !rows.contains_key(&pair.second) {
            continue;
        }
        if have_geometry.contains(&pair_id_from_image_ids(pair.first, pair.second)) {
            summary.already_in_database += 1;
            continue;
        }
        todo.push((pair, db.read_matches(pair.first, pair.second).failed_in(STAGE)?));
    }

    // The inverted file's codebook, trained once (only when there are descriptors to match).
    let needs_matching = todo.iter().any(|(_, stored)| stored.is_none());
    let codebook: Option<(Codebook, usize)> = match &options.search {
        DescriptorSearch::Ivf(ivf) if needs_matching => {
            train_codebook(db, &rows, ivf, options.seed)?.map(|book| (book, ivf.num_probes))
        }
        _ => None,
    };
    match (&options.search, &codebook) {
        (_, Some((book, probes))) => {
            summary.search = format!("ivf ({} lists, {} probes)", book.num_lists(), book.probes(*probes))
        }
        (DescriptorSearch::Ivf(_), None) => summary.search = "ivf (nothing to match)".into(),
        (DescriptorSearch::Exact, None) => {}
    }
    if !todo.is_empty() {
        tracing::info!(
            "matching: {} pairs with the {kernel:?} descriptor kernel, {} search",
            todo.len(),
            summary.search
        );
    }
    // Block schedule: image index → block; pairs grouped by (block of first, block of second).
    let index: HashMap<ImageId, usize> = rows.keys().enumerate().map(|(k, &id)| (id, k)).collect();
    let block = options.block_size.max(1);
    let mut groups: BTreeMap<(usize, usize), Vec<(ImagePair, Option<Matches>)>> = BTreeMap::new();
    for (pair, stored) in todo {
        let (a, b) = (index[&pair.first] / block, index[&pair.second] / block);
        groups.entry((a.min(b), a.max(b))).or_default().push((pair, stored));
    }
    let total: usize = groups.values().map(Vec::len).sum();
    let bar = progress.bar("matching", total as u64, "pairs");
    let threads = rayon::current_num_threads().max(1);
    let batch = (16 * threads).max(16);
    let mut loaded: HashMap<ImageId, MatchImage> = HashMap::new();
    for pairs in groups.values() {
        let needed: BTreeSet<ImageId> = pairs.iter().flat_map(|(p, _)| [p.first, p.second]).collect();
        loaded.retain(|id, _| needed.contains(id));
        let missing: Vec<&ImageRow> = needed.iter().filter(|id| !loaded.contains_key(id)).map(|id| &rows[id]).collect();
        // Reading is sequential (one connection); preparing is parallel.
        let raw: Vec<(ImageId, Features, CameraId)> = missing
            .iter()
            .map(|row| read_features(db, row).map(|f| (row.image_id, f, row.camera_id)))
            .collect::<Result<_, _>>()?;
        let prepared: Vec<(ImageId, Result<MatchImage, String>)> = raw
            .into_par_iter()
            .map(|(id, f, camera_id)| {
                let points = f.keypoints.iter().map(|k| Vector2::new(k.xy.x as f64, k.xy.y as f64)).collect();
                let prepared = SearchableDescriptors::new(&f, codebook.as_ref()).map(|descriptors| MatchImage {
                    camera_id,
                    points,
                    descriptors,
                });
                (id, prepared)
            })
            .collect();
        for (id, p) in prepared {
            let image =
                p.map_err(|e| PipelineError::bad(format!("{}: image {}: {e}", db.path().display(), rows[&id].name)))?;
            loaded.insert(id, image);
        }
        let process = |pair: &ImagePair, stored: &Option<Matches>| -> PairResult {
            let (a, b) = (&loaded[&pair.first], &loaded[&pair.second]);
            let matches = match stored {
                Some(m) => m.0.clone(),
                None => a.descriptors.match_with(&b.descriptors, &options.matching),
            };
            let mut geometry_options = options.geometry.clone();
            geometry_options.ransac.random_seed = options.seed ^ pair_id_from_image_ids(pair.first, pair.second);
            let g = estimate_two_view_geometry(
                &cameras[&a.camera_id],
                &a.points,
                &cameras[&b.camera_id],
                &b.points,
                &matches,
                &geometry_options,
            );
            PairResult {
                pair: *pair,
                matches: if stored.is_some() { None } else { Some(Matches(matches)) },
                geometry: geometry_row(g),
            }
        };
        std::thread::scope(|scope| -> Result<(), PipelineError> {
            let (tx, rx) = sync_channel::<Vec<PairResult>>(1);
            let process_ref = &process;
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().failed_in(STAGE)?;
            scope.spawn(move || {
                for part in pairs.chunks(batch) {
                    let results: Vec<PairResult> =
                        pool.install(|| part.par_iter().with_max_len(1).map(|(p, m)| process_ref(p, m)).collect());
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
                .failed_in(STAGE)?;
                for r in &results {
                    summary.processed += 1;
                    if !r.geometry.inlier_matches.is_empty() {
                        summary.verified += 1;
                        summary.inlier_matches += r.geometry.inlier_matches.len();
                    }
                }
                bar.inc(results.len() as u64);
            }
            Ok(())
        })?;
    }
    bar.finish();
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_and_orientation_from_affine_rows() {
        let row = crate::features::affine_row(3.0, 4.0, 2.5, 0.7);
        let k = keypoint_of_row(&row);
        assert_eq!((k.xy.x, k.xy.y), (3.0, 4.0));
        assert!((k.scale - 2.5).abs() < 1e-5 && (k.orientation - 0.7).abs() < 1e-5);
    }
}
