//! Large graphs without rendering (bench/synthetic/README.md): a `street` (or any kind) scene of
//! up to 10,000 images, stars from GT overlap, simulated star poses, analytic depth on demand,
//! and gluemap's motion averaging (`merge_stars`) on the result.
//!
//! ```text
//! cargo run -p gluemap-synthetic --profile bench-fast --example large_graph -- \
//!     [--kind street] [--images 10000] [--neighbors 25] [--preset pi3-like] [--seed 0] [--depth-samples 20]
//! ```
//!
//! Prints the time of each step, the peak resident memory (VmHWM), the rotation error of the
//! merged model (relative rotations of all star edges and of 100,000 random pairs against GT)
//! and the time of on-demand depth maps at 128 pixels.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use gluemap_core::estimators::{merge_stars, MergeOptions};
use gluemap_core::scene::{ImageId, Rigid3};
use gluemap_synth::{build_scene, SceneKind, SceneOptions};
use gluemap_synthetic::{
    AnalyticSource, GroundTruthSource, Preset, SimulatedStar, SyntheticBackend, SyntheticBackendOptions,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map(|kib| kib / 1024.0)
        .unwrap_or(f64::NAN)
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let mut kind = SceneKind::Street;
    let mut images = 10_000usize;
    let mut neighbors = 25usize;
    let mut preset = Preset::Pi3Like;
    let mut seed = 0u64;
    let mut depth_samples = 20usize;
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let v = it.next().unwrap_or_else(|| {
            eprintln!("error: {k} needs a value");
            std::process::exit(2)
        });
        let bad = |e: String| -> ! {
            eprintln!("error: {k} {v}: {e}");
            std::process::exit(2)
        };
        match k.as_str() {
            "--kind" => kind = v.parse().unwrap_or_else(|e: gluemap_synth::SynthError| bad(e.to_string())),
            "--images" => images = v.parse().unwrap_or_else(|e: std::num::ParseIntError| bad(e.to_string())),
            "--neighbors" => neighbors = v.parse().unwrap_or_else(|e: std::num::ParseIntError| bad(e.to_string())),
            "--preset" => preset = v.parse().unwrap_or_else(|e: gluemap_synthetic::SyntheticError| bad(e.to_string())),
            "--seed" => seed = v.parse().unwrap_or_else(|e: std::num::ParseIntError| bad(e.to_string())),
            "--depth-samples" => {
                depth_samples = v.parse().unwrap_or_else(|e: std::num::ParseIntError| bad(e.to_string()))
            }
            _ => bad("unknown argument".into()),
        }
    }
    println!(
        "{kind}, {images} images, ≤ {neighbors} neighbours per star, preset {preset}, seed {seed}, {} threads",
        rayon::current_num_threads()
    );

    let t = Instant::now();
    let scene = build_scene(&SceneOptions { num_images: images, seed, ..SceneOptions::new(kind) }).expect("scene");
    let t_scene = t.elapsed().as_secs_f64();
    let source: Arc<dyn GroundTruthSource> = Arc::new(AnalyticSource { scene });

    let t = Instant::now();
    let backend =
        SyntheticBackend::new(source.clone(), SyntheticBackendOptions::from_preset(preset, seed)).expect("backend");
    let t_backend = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let stars = backend.stars(neighbors, 0.05);
    let t_stars = t.elapsed().as_secs_f64();
    let members: usize = stars.iter().map(|s| s.members.len()).sum();

    let t = Instant::now();
    let sims: Vec<SimulatedStar> =
        stars.par_iter().map(|s| backend.simulate_with(s, false).expect("simulate")).collect();
    let t_sim = t.elapsed().as_secs_f64();
    let outliers = sims.iter().filter(|s| s.outlier).count();
    let dopp: usize = sims.iter().map(|s| s.doppelgangers.len()).sum();

    let t = Instant::now();
    let set = backend.to_star_set(&sims);
    let merged = merge_stars(&set, &MergeOptions::default()).expect("merge");
    let t_merge = t.elapsed().as_secs_f64();
    let rss = peak_rss_mib();

    println!(
        "scene {t_scene:.2} s | overlap model {t_backend:.2} s | {} stars ({members} members) from GT overlap {t_stars:.2} s | simulate {t_sim:.2} s ({outliers} outlier stars, {dopp} Doppelganger members) | merge_stars {t_merge:.2} s",
        stars.len()
    );
    println!("peak RSS {rss:.0} MiB");
    let st = &merged.stats;
    let mut reasons: HashMap<&'static str, usize> = HashMap::new();
    for (_, r) in &merged.dropped_images {
        *reasons.entry(r.describe()).or_insert(0) += 1;
    }
    println!(
        "merge: {} edges, {} rotation outliers, {} triangulation-gated, {} similarity outliers; dropped: {:?}",
        st.num_edges, st.rotation_outliers, st.triangulation_gated, st.similarity_outliers, reasons
    );

    // Rotation error of the largest component: relative rotations against GT.
    let gt = source.reconstruction();
    let Some(comp) = merged.components.first() else {
        println!("no component");
        return;
    };
    let rec = &comp.reconstruction;
    let reg: Vec<ImageId> = rec.registered_image_ids();
    let est: HashMap<ImageId, Rigid3> = reg.iter().filter_map(|&i| rec.cam_from_world(i).map(|p| (i, p))).collect();
    let rel_err = |a: ImageId, b: ImageId| -> Option<f64> {
        let (ea, eb) = (est.get(&a)?, est.get(&b)?);
        let (ga, gb) = (gt.cam_from_world(a)?, gt.cam_from_world(b)?);
        Some((eb.rotation * ea.rotation.inverse()).angle_to(&(gb.rotation * ga.rotation.inverse())).to_degrees())
    };
    let mut edge_err: Vec<f64> = stars
        .iter()
        .flat_map(|s| s.members[1..].iter().filter_map(|&m| rel_err(s.members[0], m)).collect::<Vec<_>>())
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pair_err: Vec<f64> = (0..100_000)
        .filter_map(|_| {
            let (a, b) = (reg[rng.random_range(0..reg.len())], reg[rng.random_range(0..reg.len())]);
            (a != b).then(|| rel_err(a, b)).flatten()
        })
        .collect();
    // The input: the backend's own relative rotations on the star edges.
    let mut input_err: Vec<f64> = sims
        .iter()
        .flat_map(|s| {
            let m = &s.reconstruction.members;
            let c = gt.cam_from_world(m[0].image_id).expect("gt");
            m[1..]
                .iter()
                .map(|x| {
                    let g = gt.cam_from_world(x.image_id).expect("gt");
                    let rel_gt = g.rotation * c.rotation.inverse();
                    let rel_est = x.cam_from_star.rotation * m[0].cam_from_star.rotation.inverse();
                    rel_est.angle_to(&rel_gt).to_degrees()
                })
                .collect::<Vec<_>>()
        })
        .collect();
    println!(
        "largest component: {} / {} images ({} components, {} dropped)",
        reg.len(),
        gt.registered_image_ids().len(),
        merged.components.len(),
        merged.dropped_images.len()
    );
    println!(
        "rotation error (deg), median / 90th pct: input star edges {:.3} / {:.3} | merged, star edges {:.3} / {:.3} | merged, 100k random pairs {:.3} / {:.3}",
        percentile(&mut input_err, 0.5),
        percentile(&mut input_err, 0.9),
        percentile(&mut edge_err, 0.5),
        percentile(&mut edge_err, 0.9),
        percentile(&mut pair_err, 0.5),
        percentile(&mut pair_err, 0.9)
    );

    // Analytic depth on demand (128-pixel maps) for a few members.
    let mut o = *backend.options();
    o.depth_max_side = 128;
    let t = Instant::now();
    let with_depth = SyntheticBackend::new(source, o).expect("backend");
    let t_rebuild = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut pixels = 0;
    for s in stars.iter().step_by((stars.len() / depth_samples.max(1)).max(1)).take(depth_samples) {
        let d = with_depth.member_depth(s, s.members[1]).expect("depth");
        pixels += d.depth.iter().filter(|v| **v > 0.0).count();
    }
    let t_depth = t.elapsed().as_secs_f64();
    println!(
        "on-demand depth: {depth_samples} member maps at 128 px in {t_depth:.3} s ({:.1} ms each, {pixels} valid pixels; backend rebuild {t_rebuild:.2} s)",
        1000.0 * t_depth / depth_samples.max(1) as f64
    );
}
