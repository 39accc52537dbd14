//! Calibration of the presets: pose AUC@1/3/5/10 of pure star output against ground truth, per
//! preset, on synthetic scenes (docs/synthetic-backend.md, "Calibration").
//!
//! ```text
//! cargo run -p gluemap-synthetic --profile bench-fast --example calibrate -- \
//!     [--images 60] [--seeds 3] [--neighbors 25] [--preset pi3-like] [--multipliers 0.5,1,2] [--kinds courtyard,room]
//! ```
//!
//! For every scene kind and seed: a scene of `--images` 640 × 480 images (`build_scene`, no
//! rendering), stars of up to `--neighbors` neighbours from GT overlap, every star simulated
//! (poses; depth on a 64-pixel grid for the depth error), then per preset:
//!
//! * AUC over **all pairs of members** of each star (the analogue of the paper's feedforward
//!   rows, which score every pair of a feedforward reconstruction) and over **star edges**;
//! * the median relative depth error after aligning each map's median to GT (`|D/s − z| / z`,
//!   artefacts included).
//!
//! `--multipliers` scales every pose σ of the preset (all other settings kept): the sweep used
//! to tune the presets; `--spread` and `--outliers` override the difficulty spread and the
//! outlier-star fraction.

use std::sync::Arc;

use gluemap_core::eval::auc::auc_exact;
use gluemap_synth::{build_scene, SceneKind, SceneOptions, ALL_SCENE_KINDS};
use gluemap_synthetic::metrics::{star_pose_errors, StarPoseErrors};
use gluemap_synthetic::{AnalyticSource, GroundTruthSource, Preset, SyntheticBackend, SyntheticBackendOptions};
use rayon::prelude::*;

struct Args {
    images: usize,
    seeds: u64,
    neighbors: usize,
    presets: Vec<Preset>,
    multipliers: Vec<f64>,
    kinds: Vec<SceneKind>,
    spread: Option<f64>,
    outliers: Option<f64>,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        images: 60,
        seeds: 3,
        neighbors: 25,
        presets: vec![Preset::Pi3Like, Preset::VggtLike, Preset::MapAnythingLike],
        multipliers: vec![1.0],
        kinds: ALL_SCENE_KINDS.to_vec(),
        spread: None,
        outliers: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut v = || it.next().ok_or(format!("{k} needs a value"));
        match k.as_str() {
            "--images" => a.images = v()?.parse().map_err(|e| format!("--images: {e}"))?,
            "--seeds" => a.seeds = v()?.parse().map_err(|e| format!("--seeds: {e}"))?,
            "--neighbors" => a.neighbors = v()?.parse().map_err(|e| format!("--neighbors: {e}"))?,
            "--preset" => a.presets = vec![v()?.parse().map_err(|e| format!("--preset: {e}"))?],
            "--multipliers" => {
                a.multipliers = v()?
                    .split(',')
                    .map(|s| s.parse::<f64>().map_err(|e| format!("--multipliers: {e}")))
                    .collect::<Result<_, _>>()?
            }
            "--kinds" => {
                a.kinds = v()?
                    .split(',')
                    .map(|s| s.parse::<SceneKind>().map_err(|e| format!("--kinds: {e}")))
                    .collect::<Result<_, _>>()?
            }
            "--spread" => a.spread = Some(v()?.parse().map_err(|e| format!("--spread: {e}"))?),
            "--outliers" => a.outliers = Some(v()?.parse().map_err(|e| format!("--outliers: {e}"))?),
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(a)
}

fn main() {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    // Scenes are shared by every preset and multiplier (same stars, same GT).
    let mut scenes = Vec::new();
    for &kind in &args.kinds {
        for seed in 0..args.seeds {
            let o = SceneOptions { num_images: args.images, seed, ..SceneOptions::new(kind) };
            let scene = build_scene(&o).unwrap_or_else(|e| panic!("{kind}: {e}"));
            scenes.push(Arc::new(AnalyticSource { scene }) as Arc<dyn GroundTruthSource>);
        }
    }
    println!(
        "{} scenes ({} kinds × {} seeds, {} images each), stars of ≤ {} neighbours",
        scenes.len(),
        args.kinds.len(),
        args.seeds,
        args.images,
        args.neighbors
    );
    println!("preset            ×σ    | all pairs AUC@1  @3    @5    @10  | star edges AUC@1  @3    @5    @10  | depth rel. err | stars  pairs");
    for &preset in &args.presets {
        for &mult in &args.multipliers {
            let mut errors = StarPoseErrors::default();
            let mut depth_err: Vec<f64> = Vec::new();
            let mut num_stars = 0;
            for (k, source) in scenes.iter().enumerate() {
                let mut o = SyntheticBackendOptions::from_preset(preset, 1000 + k as u64);
                o.noise.pose = o.noise.pose.scaled(mult);
                if let Some(x) = args.spread {
                    o.noise.difficulty_spread = x;
                }
                if let Some(x) = args.outliers {
                    o.noise.outlier_star_fraction = x;
                }
                o.depth_max_side = 64;
                let b = SyntheticBackend::new(source.clone(), o).expect("backend");
                let stars = b.stars(args.neighbors, 0.05);
                num_stars += stars.len();
                let gt = source.reconstruction();
                let per: Vec<(StarPoseErrors, Vec<f64>)> = stars
                    .par_iter()
                    .enumerate()
                    .map(|(l, s)| {
                        // Depth of every 4th star only (the pose metrics use all).
                        let sim = b.simulate_with(s, l % 4 == 0).expect("simulate");
                        let mut rel = Vec::new();
                        for m in sim.reconstruction.members.iter().filter(|m| m.depth.is_some()) {
                            let d = m.depth.as_ref().expect("depth");
                            let z = source.depth(m.image_id, d.width, d.height).expect("gt depth");
                            let mut ratio: Vec<f64> = d
                                .depth
                                .iter()
                                .zip(&z)
                                .filter(|(a, b)| **a > 0.0 && **b > 0.0)
                                .map(|(a, b)| *a as f64 / *b as f64)
                                .collect();
                            if ratio.is_empty() {
                                continue;
                            }
                            let k = ratio.len() / 2;
                            let med = *ratio.select_nth_unstable_by(k, f64::total_cmp).1;
                            rel.extend(ratio.iter().map(|r| (r / med - 1.0).abs()));
                        }
                        (star_pose_errors(gt, &sim.reconstruction), rel)
                    })
                    .collect();
                for (e, r) in per {
                    errors.extend(e);
                    depth_err.extend(r);
                }
            }
            let a = |v: &[f64]| [1.0, 3.0, 5.0, 10.0].map(|t| auc_exact(v, t));
            let (p, e) = (a(&errors.all_pairs), a(&errors.star_edges));
            let n = depth_err.len();
            let med_depth = if n == 0 { f64::NAN } else { *depth_err.select_nth_unstable_by(n / 2, f64::total_cmp).1 };
            println!(
                "{:<17} {:<5.2} | {:>15.1} {:>5.1} {:>5.1} {:>5.1} | {:>16.1} {:>5.1} {:>5.1} {:>5.1} | {:>14.4} | {:>5} {:>6}",
                preset.name(), mult, p[0], p[1], p[2], p[3], e[0], e[1], e[2], e[3], med_depth, num_stars, errors.all_pairs.len()
            );
        }
    }
}
