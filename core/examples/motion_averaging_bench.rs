//! Scale benchmark of global motion averaging (rotation + similarity averaging).
//!
//! ```text
//! cargo run --release -p gluemap-core --example motion_averaging_bench -- [N] [--neighbors K]
//!     [--rotation-noise-deg 1] [--direction-noise-deg 2] [--outlier-stars 0.1] [--seed 1]
//!     [--swapped-members 0] [--scene grid|ring] [--eval] [--anchor-dir DIR]
//!     [--formulation scaled|convex] [--baseline-frame star-mean|member]
//! ```
//!
//! Builds a synthetic scene of `N` cameras (grid: looking down at a ground plane; ring: looking
//! inward), simulates one star per image with `K` neighbours (default 25), merges the stars and
//! prints the time of rotation and of similarity averaging and the peak resident memory
//! (`VmHWM` of /proc/self/status) before and after the merge. `--eval` also scores the result
//! with the COLMAP protocol (AUC@1/3/5; all N² pairs, so slow and memory-hungry for large N).
//! `--anchor-dir DIR` prepares the pycolmap rotation-averaging anchor
//! (tests/python/motion_averaging_anchor.py): it writes the ground-truth rotations
//! (`gt.txt`), the relative rotations pycolmap gets (`pairs.txt`: per unordered pair the star
//! edge of highest overlap, the reference's selection, reference-notes.md §11.1), and our
//! rotation averaging's estimates on those same edges (`ours_pairs.txt`) and on all star
//! edges (`ours_all.txt`), with their times (`ours_timing.txt`).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use gluemap_core::estimators::motion_averaging::{merge_stars, BaselineFrame, MergeOptions};
use gluemap_core::estimators::rotation_averaging::{average_rotations, RelativeRotation, RotationAveragingOptions};
use gluemap_core::estimators::similarity_averaging::Formulation;
use gluemap_core::estimators::star_simulation::{grid_scene, ring_scene, simulate_stars, StarSimulationOptions};
use gluemap_core::estimators::SimulatedStars;
use gluemap_core::eval::{evaluate, Protocol};
use gluemap_core::scene::Reconstruction;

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
    let mut opts = StarSimulationOptions {
        rotation_noise_deg: 1.0,
        direction_noise_deg: 2.0,
        outlier_star_fraction: 0.1,
        ..Default::default()
    };
    let mut scene = "grid".to_string();
    let mut eval = false;
    let mut anchor: Option<String> = None;
    let mut merge_opts = MergeOptions::default();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut val = || it.next().cloned().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--neighbors" => opts.max_neighbors = val().parse().expect("--neighbors"),
            "--rotation-noise-deg" => opts.rotation_noise_deg = val().parse().expect("--rotation-noise-deg"),
            "--direction-noise-deg" => opts.direction_noise_deg = val().parse().expect("--direction-noise-deg"),
            "--outlier-stars" => opts.outlier_star_fraction = val().parse().expect("--outlier-stars"),
            "--swapped-members" => opts.swapped_member_fraction = val().parse().expect("--swapped-members"),
            "--seed" => opts.seed = val().parse().expect("--seed"),
            "--scene" => scene = val(),
            "--eval" => eval = true,
            "--anchor-dir" => anchor = Some(val()),
            "--formulation" => {
                merge_opts.similarity.formulation = match val().as_str() {
                    "convex" => Formulation::Convex,
                    _ => Formulation::Scaled,
                }
            }
            "--baseline-frame" => {
                merge_opts.baseline_frame = match val().as_str() {
                    "member" => BaselineFrame::Member,
                    _ => BaselineFrame::StarMean,
                }
            }
            s => n = s.parse().unwrap_or_else(|_| panic!("unknown argument {s}")),
        }
    }
    let t = Instant::now();
    let gt = if scene == "ring" { ring_scene(n, opts.seed) } else { grid_scene(n, opts.seed) };
    let sim = simulate_stars(&gt, &opts).expect("simulate");
    let sim_s = t.elapsed().as_secs_f64();
    let hwm_before = vm_hwm_mib();
    if let Some(dir) = &anchor {
        write_anchor(Path::new(dir), &gt, &sim);
    }
    let t = Instant::now();
    let res = merge_stars(&sim.stars, &merge_opts).expect("merge");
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

fn write_rotations(path: &Path, ids: &[u32], rots: &BTreeMap<usize, nalgebra::UnitQuaternion<f64>>) {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
    for (&k, q) in rots {
        let q = q.quaternion();
        writeln!(f, "{} {} {} {} {}", ids[k], q.w, q.i, q.j, q.k).unwrap();
    }
}

/// Files of the pycolmap anchor (see the module docs).
fn write_anchor(dir: &Path, gt: &Reconstruction, sim: &SimulatedStars) {
    std::fs::create_dir_all(dir).expect("create anchor dir");
    let ids: Vec<u32> = gt.registered_image_ids();
    let index: BTreeMap<u32, usize> = ids.iter().enumerate().map(|(k, &id)| (id, k)).collect();
    let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("gt.txt")).expect("create"));
    for &id in &ids {
        let q = gt.cam_from_world(id).unwrap().quat_wxyz();
        writeln!(f, "{id} {} {} {} {}", q[0], q[1], q[2], q[3]).unwrap();
    }
    drop(f);
    let mut all = Vec::new();
    for star in &sim.stars.stars {
        for k in 1..star.views.len() {
            let i = index[&star.views[0].image_id];
            let j = index[&star.views[k].image_id];
            all.push(RelativeRotation {
                i,
                j,
                rotation: star.member_from_center(k).rotation,
                weight: star.views[k].overlap,
            });
        }
    }
    // Per unordered pair the edge of highest overlap, expressed as min → max.
    let mut best: BTreeMap<(usize, usize), RelativeRotation> = BTreeMap::new();
    for e in &all {
        let key = (e.i.min(e.j), e.i.max(e.j));
        let oriented = if e.i < e.j {
            *e
        } else {
            RelativeRotation { i: e.j, j: e.i, rotation: e.rotation.inverse(), weight: e.weight }
        };
        match best.get(&key) {
            Some(b) if b.weight >= e.weight => {}
            _ => {
                best.insert(key, oriented);
            }
        }
    }
    let pairs: Vec<RelativeRotation> = best.into_values().collect();
    let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("pairs.txt")).expect("create"));
    for e in &pairs {
        let q = e.rotation.quaternion();
        writeln!(f, "{} {} {} {} {} {} {}", ids[e.i], ids[e.j], q.w, q.i, q.j, q.k, e.weight).unwrap();
    }
    drop(f);
    let mut timing = String::new();
    for (name, edges) in [("pairs", &pairs), ("all", &all)] {
        let t = Instant::now();
        let res = average_rotations(ids.len(), edges, &ra_options()).expect("rotation averaging");
        let secs = t.elapsed().as_secs_f64();
        let mut rots = BTreeMap::new();
        if let Some(c) = res.components.first() {
            for (&v, r) in c.nodes.iter().zip(&c.rotations) {
                rots.insert(v, *r);
            }
        }
        write_rotations(&dir.join(format!("ours_{name}.txt")), &ids, &rots);
        timing.push_str(&format!("{name} {secs} {} {}\n", edges.len(), res.iterations));
    }
    std::fs::write(dir.join("ours_timing.txt"), timing).expect("write timing");
}

/// Rotation-averaging options of the anchor runs; `GLUEMAP_RA_STEP_TOLERANCE` (radians) overrides
/// the step tolerance for tolerance studies.
fn ra_options() -> RotationAveragingOptions {
    let mut o = RotationAveragingOptions::default();
    if let Some(t) = std::env::var("GLUEMAP_RA_STEP_TOLERANCE").ok().and_then(|v| v.parse().ok()) {
        o.step_tolerance_rad = t;
    }
    o
}
