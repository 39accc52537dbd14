//! Bundle-adjustment benchmark driver (used by `bench/ba/run_bench.py`).
//!
//! ```text
//! ba_bench solve DIR [--loss trivial|huber|cauchy|soft_l1] [--loss-scale 1] [--threads 2]
//!                    [--max-iterations 100] [--solver auto|dense|sparse|iterative]
//!                    [--refine-focal true] [--refine-principal-point false] [--refine-extra true]
//!                    [--mixed-precision true]
//! ba_bench rms DIR
//! ```
//!
//! `solve` bundle-adjusts the COLMAP binary model in DIR (not written back) and prints one
//! line with `time_s=` (the solve, excluding reading) and `final_rms_px=`; `rms` prints the
//! RMS reprojection error of a model, computed by the same code (so both tools' results are
//! measured identically): `√(Σ‖π(X) − x‖² / N)` over all observations, a failed projection
//! counting as 0 (COLMAP's residual convention).
//!
//! Models are read with `gluemap_interop::model::read_model` (any COLMAP 3.x/4.x model).

use std::path::Path;
use std::time::Instant;

use gluemap_core::optim::bundle_adjustment::{bundle_adjust, BundleAdjustmentOptions, LinearSolverSelection};
use gluemap_core::optim::{BuiltinLoss, LossKind};
use gluemap_core::scene::Reconstruction;

/// RMS reprojection error over all observations (failed projection = 0).
fn rms(rec: &Reconstruction) -> f64 {
    let mut sum = 0.0;
    let mut n = 0usize;
    for p in rec.points3d.values() {
        for t in &p.track {
            let image = &rec.images[&t.image_id];
            let Some(pose) = rec.cam_from_world(t.image_id) else { continue };
            let cam = &rec.cameras[&image.camera_id];
            if let Some(xy) = cam.img_from_world(&pose, &p.xyz) {
                sum += (xy - image.points2d[t.point2d_idx as usize].xy).norm_squared();
            }
            n += 1;
        }
    }
    (sum / n.max(1) as f64).sqrt()
}

fn parse_bool(s: &str) -> Result<bool, String> {
    match s {
        "true" | "1" => Ok(true),
        "false" | "0" => Ok(false),
        _ => Err(format!("expected true/false, got {s}")),
    }
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        return Err("usage: ba_bench solve|rms DIR [options]".into());
    }
    let dir = Path::new(&args[2]);
    let mut rec = gluemap_interop::model::read_model(dir).map_err(|e| e.to_string())?;
    if args[1] == "rms" {
        println!("rms_px={:.9} observations={}", rms(&rec), rec.num_observations());
        return Ok(());
    }
    let mut o = BundleAdjustmentOptions::default();
    let mut kind = LossKind::Trivial;
    let mut scale = 1.0;
    let mut i = 3;
    while i < args.len() {
        let v = args.get(i + 1).ok_or(format!("{} needs a value", args[i]))?;
        match args[i].as_str() {
            "--loss" => kind = v.parse()?,
            "--loss-scale" => scale = v.parse().map_err(|e| format!("{e}"))?,
            "--threads" => o.num_threads = Some(v.parse().map_err(|e| format!("{e}"))?),
            "--max-iterations" => o.solver.max_num_iterations = v.parse().map_err(|e| format!("{e}"))?,
            "--refine-focal" => o.refine_focal_length = parse_bool(v)?,
            "--refine-principal-point" => o.refine_principal_point = parse_bool(v)?,
            "--refine-extra" => o.refine_extra_params = parse_bool(v)?,
            "--mixed-precision" => {
                if !parse_bool(v)? {
                    o.solver.dense_mixed_precision_min_unknowns = usize::MAX;
                }
            }
            "--solver" => {
                o.linear_solver = match v.as_str() {
                    "auto" => LinearSolverSelection::Auto,
                    "dense" => LinearSolverSelection::Dense,
                    "sparse" => LinearSolverSelection::Sparse,
                    "iterative" => LinearSolverSelection::Iterative,
                    _ => return Err(format!("unknown solver {v}")),
                }
            }
            a => return Err(format!("unknown option {a}")),
        }
        i += 2;
    }
    o.loss = BuiltinLoss::new(kind, scale)?;
    let initial = rms(&rec);
    let t = Instant::now();
    let s = bundle_adjust(&mut rec, &o).map_err(|e| e.to_string())?;
    let time = t.elapsed().as_secs_f64();
    println!(
        "time_s={time:.4} initial_rms_px={initial:.9} final_rms_px={:.9} iterations={} termination={} solver={} summary_final_rms_px={:.9} t_solver={:.3} t_eval={:.3} t_lin={:.3} t_solve={:.3} linear_iterations={} mixed_fallbacks={}",
        rms(&rec),
        s.iterations,
        s.termination.name(),
        s.linear_solver.map_or("none", |k| k.name()),
        s.final_rms_px,
        s.time_solver_s,
        s.time_evaluate_s,
        s.time_linearize_s,
        s.time_linear_solve_s,
        s.linear_solver_iterations,
        s.mixed_precision_fallbacks
    );
    Ok(())
}
