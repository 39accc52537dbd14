//! Scale benchmark of global motion averaging (rotation + similarity averaging).
//!
//! ```text
//! cargo run --release -p gluemap-core --example motion_averaging_bench -- [N] [--neighbors K]
//!     [--rotation-noise-deg 1] [--direction-noise-deg 2] [--outlier-stars 0.1] [--seed 1]
//!     [--scene grid|ring] [--eval] [--dump-rotations FILE]
//! ```
//!
//! Builds a synthetic scene of `N` cameras (grid: looking down at a ground plane; ring: looking
//! inward), simulates one star per image with `K` neighbours (default 25), merges the stars and
//! prints the time of rotation and of similarity averaging and the peak resident memory
//! (`VmHWM` of /proc/self/status) before and after the merge. `--eval` also scores the result
//! with the COLMAP protocol (AUC@1/3/5; all N² pairs, so slow and memory-hungry for large N).
//! `--dump-rotations FILE` writes the relative rotations given to rotation averaging and the
//! ground truth for the pycolmap anchor (bench/motion_averaging/pycolmap_anchor.py).

use std::io::Write;
use std::time::Instant;

use gluemap_core::estimators::motion_averaging::{merge_stars, MergeOptions};
use gluemap_core::estimators::star_simulation::{grid_scene, ring_scene, simulate_stars, StarSimulationOptions};
use gluemap_core::eval::{evaluate, Protocol};

fn vm_hwm_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmHWM:")).map(|l| l.to_string()))
        .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse::<f64>().ok()))
        .map(|kib| kib / 1024.0)
        .unwrap_or(f64::NAN)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut n = 1000usize;
    let mut opts = StarSimulationOptions { rotation_noise_deg: 1.0, direction_noise_deg: 2.0, outlier_star_fraction: 0.1, ..Default::default() };
    let mut scene = "grid".to_string();
    let mut eval = false;
    let mut dump: Option<String> = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut val = || it.next().cloned().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--neighbors" => opts.max_neighbors = val().parse().expect("--neighbors"),
            "--rotation-noise-deg" => opts.rotation_noise_deg = val().parse().expect("--rotation-noise-deg"),
            "--direction-noise-deg" => opts.direction_noise_deg = val().parse().expect("--direction-noise-deg"),
            "--outlier-stars" => opts.outlier_star_fraction = val().parse().expect("--outlier-stars"),
            "--seed" => opts.seed = val().parse().expect("--seed"),
            "--scene" => scene = val(),
            "--eval" => eval = true,
            "--dump-rotations" => dump = Some(val()),
            s => n = s.parse().unwrap_or_else(|_| panic!("unknown argument {s}")),
        }
    }
    let t = Instant::now();
    let gt = if scene == "ring" { ring_scene(n, opts.seed) } else { grid_scene(n, opts.seed) };
    let sim = simulate_stars(&gt, &opts).expect("simulate");
    let sim_s = t.elapsed().as_secs_f64();
    let hwm_before = vm_hwm_mib();
    if let Some(path) = &dump {
        let mut f = std::io::BufWriter::new(std::fs::File::create(path).expect("create dump"));
        // Lines: "gt image_id qw qx qy qz" then "edge i j qw qx qy qz weight" (cam_j_from_cam_i).
        for id in gt.registered_image_ids() {
            let q = gt.cam_from_world(id).unwrap().quat_wxyz();
            writeln!(f, "gt {id} {} {} {} {}", q[0], q[1], q[2], q[3]).unwrap();
        }
        for star in &sim.stars.stars {
            for k in 1..star.views.len() {
                let q = star.member_from_center(k).quat_wxyz();
                writeln!(f, "edge {} {} {} {} {} {} {}", star.views[0].image_id, star.views[k].image_id, q[0], q[1], q[2], q[3], star.views[k].overlap).unwrap();
            }
        }
    }
    let t = Instant::now();
    let res = merge_stars(&sim.stars, &MergeOptions::default()).expect("merge");
    let merge_s = t.elapsed().as_secs_f64();
    let hwm_after = vm_hwm_mib();
    let s = &res.stats;
    println!(
        "scene={scene} images={n} stars={} edges={} neighbours={} | simulate {sim_s:.2} s | merge {merge_s:.2} s (rotation {:.2} s / {} it, similarity {:.2} s / {} it) | VmHWM {hwm_before:.0} MiB before merge, {hwm_after:.0} MiB after | components {} (largest {} images), dropped {} | rotation outliers {}, similarity outliers {}",
        s.num_stars,
        s.num_edges,
        opts.max_neighbors,
        s.rotation_seconds,
        s.rotation_iterations,
        s.similarity_seconds,
        s.similarity_iterations,
        res.components.len(),
        res.components.first().map(|c| c.reconstruction.images.len()).unwrap_or(0),
        res.dropped_images.len(),
        s.rotation_outliers,
        s.similarity_outliers,
    );
    if eval {
        if let Some(c) = res.components.first() {
            let r = evaluate(&gt, &c.reconstruction, Protocol::Colmap, &[1.0, 3.0, 5.0]).expect("evaluate");
            println!(
                "eval (colmap protocol): registered {}/{}, median rotation error {:.3}°, median translation error {:.3}°, AUC@1/3/5 = {:.2} / {:.2} / {:.2}",
                r.registered,
                r.total,
                r.median_rotation_error_deg.unwrap_or(f64::NAN),
                r.median_translation_error_deg.unwrap_or(f64::NAN),
                r.auc_at(1.0).unwrap_or(f64::NAN),
                r.auc_at(3.0).unwrap_or(f64::NAN),
                r.auc_at(5.0).unwrap_or(f64::NAN)
            );
        }
    }
}
