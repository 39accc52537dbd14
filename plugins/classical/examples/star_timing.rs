//! Per-star timing of the classical reconstructor on a synthetic star of 26 images with
//! about 6–7k keypoints each (one core).
//!
//! `cargo run --release -p gluemap-classical --example star_timing [-- NUM_POINTS REPEATS]`

use std::sync::Arc;
use std::time::Instant;

use gluemap_classical::synthetic::{build_synthetic_scene, SyntheticSceneOptions};
use gluemap_classical::{ClassicalOptions, ClassicalReconstructor};
use gluemap_core::pipeline::stages::Star;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let num_points: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(10_000);
    let repeats: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let scene = build_synthetic_scene(&SyntheticSceneOptions {
        num_images: 26,
        num_points,
        outlier_fraction: 0.02,
        ..SyntheticSceneOptions::default()
    });
    let kp: Vec<usize> = scene.graph.images.values().map(|im| im.keypoints.len()).collect();
    let inliers: usize = scene.graph.pairs.values().filter(|p| p.inlier_matches.len() >= 1).count();
    println!(
        "26 images, keypoints per image {}..{} (mean {:.0}), {} verified pairs",
        kp.iter().min().unwrap_or(&0),
        kp.iter().max().unwrap_or(&0),
        kp.iter().sum::<usize>() as f64 / kp.len().max(1) as f64,
        inliers
    );
    let graph = Arc::new(scene.graph.clone());
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("one-thread pool");
    for (name, options) in [
        ("default", ClassicalOptions::default()),
        ("no BA", ClassicalOptions { local_ba: false, ..ClassicalOptions::default() }),
        ("BA on all points", ClassicalOptions { ba_max_points: usize::MAX, ..ClassicalOptions::default() }),
    ] {
        let r = ClassicalReconstructor::new(graph.clone(), options);
        for centre in [1u32, 13] {
            let mut members = vec![centre];
            members.extend((1..=26).filter(|&i| i != centre));
            let star = Star { members };
            let mut best = f64::INFINITY;
            let mut last = None;
            for _ in 0..repeats {
                let t = Instant::now();
                let out = pool.install(|| r.reconstruct_with_stats(&star)).expect("star");
                best = best.min(t.elapsed().as_secs_f64());
                last = Some(out);
            }
            let Some((rec, s)) = last else { continue };
            println!(
                "{name:>17} centre {centre:>2}: best {:.3} s  [setup {:.3}  incremental {:.3}  ba+filter {:.3}  output {:.3}]  members {}  points {}  obs {}  ba passes {} iters {} obs {} rms {:.3}->{:.3} px",
                best,
                s.time_setup_s,
                s.time_incremental_s,
                s.time_ba_s,
                s.time_output_s,
                rec.members.len(),
                s.num_points,
                s.num_observations,
                s.ba.passes,
                s.ba.iterations,
                s.ba.num_observations,
                s.ba.initial_rms_px,
                s.ba.final_rms_px
            );
            let c = rec.members[0].image_id;
            let (mut rot, mut dir) = (0.0f64, 0.0f64);
            let mut scales = Vec::new();
            for m in &rec.members[1..] {
                let Some(truth) = scene.true_relative_pose(c, m.image_id) else { continue };
                rot = rot.max((m.cam_from_star.rotation * truth.rotation.inverse()).angle().to_degrees());
                dir = dir.max(m.cam_from_star.center().angle(&truth.center()).to_degrees());
                scales.push(m.cam_from_star.center().norm() / truth.center().norm());
            }
            let spread =
                scales.iter().copied().fold(f64::MIN, f64::max) / scales.iter().copied().fold(f64::MAX, f64::min);
            println!("{:>30} max rotation error {rot:.4}°, direction {dir:.4}°, scale spread {spread:.5}", "");
        }
    }
}
