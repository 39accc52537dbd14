//! Large graphs without rendering (bench/synthetic/README.md): a `street` (or any kind) scene of
//! up to 10,000 images, stars from GT overlap, simulated star poses, analytic depth on demand,
//! and gluemap's motion averaging (`merge_stars`) on the result.
//!
//! ```text
//! cargo run -p gluemap-synthetic --profile bench-fast --example large_graph -- \
//!     [--kind street] [--images 10000] [--neighbors 25] [--preset pi3-like] [--seed 0] [--depth-samples 20] \
//!     [--similarity-init unit|tree] [--augmented-ba DEPTH_SIDE_PX] [--virtual-weight W]
//! ```
//!
//! Prints the time of each step, the peak resident memory (VmHWM), the errors of the merged model
//! (relative rotations of all star edges and of 100,000 random pairs against GT, and its scale
//! drift: estimated over true camera distance) and the time of on-demand depth maps at 128
//! pixels. With `--augmented-ba N` it then runs the hybrid half as the pipeline does, with star
//! depth at `N` pixels: depth covisibility, virtual points, motion averaging, virtual tracks and
//! the augmented bundle adjustment ([`augmented_ba`]), with their times, memory and errors.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use gluemap_core::estimators::{merge_stars, MergeOptions, StarScaleInit};
use gluemap_core::pipeline::stages::Star;
use gluemap_core::scene::{ImageId, Reconstruction, Rigid3};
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
    let mut similarity_init = StarScaleInit::Unit;
    let mut augmented_ba_depth_side = 0u32;
    let mut virtual_weight = gluemap_core::pipeline::config::PipelineConfig::default().bundle_adjustment.virtual_weight;
    let mut similarity_iterations = MergeOptions::default().similarity.max_iterations;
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
            "--similarity-iterations" => {
                similarity_iterations = v.parse().unwrap_or_else(|e: std::num::ParseIntError| bad(e.to_string()))
            }
            "--augmented-ba" => {
                augmented_ba_depth_side = v.parse().unwrap_or_else(|e: std::num::ParseIntError| bad(e.to_string()))
            }
            "--virtual-weight" => {
                virtual_weight = v.parse().unwrap_or_else(|e: std::num::ParseFloatError| bad(e.to_string()))
            }
            "--similarity-init" => {
                similarity_init = match v.as_str() {
                    "tree" => StarScaleInit::Tree,
                    "unit" => StarScaleInit::Unit,
                    _ => bad("expected tree or unit".into()),
                }
            }
            _ => bad("unknown argument".into()),
        }
    }
    println!(
        "{kind}, {images} images, ≤ {neighbors} neighbours per star, preset {preset}, seed {seed}, similarity initialisation {similarity_init:?}, {} threads",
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
    let mut merge_options = MergeOptions::default();
    merge_options.similarity.initialization = similarity_init;
    merge_options.similarity.max_iterations = similarity_iterations;
    let merged = merge_stars(&set, &merge_options).expect("merge");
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
        "merge: {} edges, {} rotation outliers, {} triangulation-gated, {} similarity outliers, {} similarity iterations; dropped: {:?}",
        st.num_edges, st.rotation_outliers, st.triangulation_gated, st.similarity_outliers, st.similarity_iterations, reasons
    );

    let gt = source.reconstruction();
    let Some(comp) = merged.components.first() else {
        println!("no component");
        return;
    };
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
        comp.reconstruction.registered_image_ids().len(),
        gt.registered_image_ids().len(),
        merged.components.len(),
        merged.dropped_images.len()
    );
    println!(
        "input star edges: rotation error median / 90th pct {:.3} / {:.3} deg",
        percentile(&mut input_err, 0.5),
        percentile(&mut input_err, 0.9)
    );
    print_model_errors("merged", &comp.reconstruction, gt, &stars, seed);

    // Analytic depth on demand (128-pixel maps) for a few members.
    let mut o = *backend.options();
    o.depth_max_side = 128;
    let t = Instant::now();
    let with_depth = SyntheticBackend::new(source.clone(), o).expect("backend");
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
    drop((sims, set, merged, with_depth));

    if augmented_ba_depth_side > 0 {
        let mut o = *backend.options();
        o.depth_max_side = augmented_ba_depth_side;
        let backend = SyntheticBackend::new(source.clone(), o).expect("backend");
        augmented_ba(&backend, &stars, similarity_init, virtual_weight, seed);
    }
}

/// Errors of `rec` against `gt`: relative rotations of all star edges and of 100,000 random pairs,
/// and the scale drift (estimated over true camera distance, relative to that ratio's median: a
/// model without drift has every ratio near 1).
fn print_model_errors(label: &str, rec: &Reconstruction, gt: &Reconstruction, stars: &[Star], seed: u64) {
    let reg: Vec<ImageId> = rec.registered_image_ids();
    if reg.len() < 2 {
        println!("{label}: {} registered images", reg.len());
        return;
    }
    let est: HashMap<ImageId, Rigid3> = reg.iter().filter_map(|&i| rec.cam_from_world(i).map(|p| (i, p))).collect();
    let rel_err = |a: ImageId, b: ImageId| -> Option<f64> {
        let (ea, eb) = (est.get(&a)?, est.get(&b)?);
        let (ga, gb) = (gt.cam_from_world(a)?, gt.cam_from_world(b)?);
        Some((eb.rotation * ea.rotation.inverse()).angle_to(&(gb.rotation * ga.rotation.inverse())).to_degrees())
    };
    let dist_ratio = |a: ImageId, b: ImageId| -> Option<f64> {
        let (ea, eb) = (est.get(&a)?, est.get(&b)?);
        let (ga, gb) = (gt.cam_from_world(a)?, gt.cam_from_world(b)?);
        let d = (gb.center() - ga.center()).norm();
        (d > 0.0).then(|| (eb.center() - ea.center()).norm() / d)
    };
    let on_edges = |f: &dyn Fn(ImageId, ImageId) -> Option<f64>| -> Vec<f64> {
        stars
            .iter()
            .flat_map(|s| s.members[1..].iter().filter_map(|&m| f(s.members[0], m)).collect::<Vec<_>>())
            .collect()
    };
    let on_pairs = |f: &dyn Fn(ImageId, ImageId) -> Option<f64>, rng: &mut ChaCha8Rng| -> Vec<f64> {
        (0..100_000)
            .filter_map(|_| {
                let (a, b) = (reg[rng.random_range(0..reg.len())], reg[rng.random_range(0..reg.len())]);
                (a != b).then(|| f(a, b)).flatten()
            })
            .collect()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut edge_err, mut pair_err) = (on_edges(&rel_err), on_pairs(&rel_err, &mut rng));
    let (mut edge_ratio, mut pair_ratio) = (on_edges(&dist_ratio), on_pairs(&dist_ratio, &mut rng));
    let spread = |v: &mut Vec<f64>| -> (f64, f64) {
        let m = percentile(v, 0.5);
        (percentile(v, 0.1) / m, percentile(v, 0.9) / m)
    };
    let ((e10, e90), (p10, p90)) = (spread(&mut edge_ratio), spread(&mut pair_ratio));
    println!(
        "{label}: rotation error (deg), median / 90th pct: star edges {:.3} / {:.3} | 100k random pairs {:.3} / {:.3}",
        percentile(&mut edge_err, 0.5),
        percentile(&mut edge_err, 0.9),
        percentile(&mut pair_err, 0.5),
        percentile(&mut pair_err, 0.9)
    );
    println!(
        "{label}: scale drift (estimated / true distance over its median), 10th / 90th pct: star edges {e10:.3} / {e90:.3} | 100k random pairs {p10:.3} / {p90:.3}"
    );
}

/// The hybrid half at scale (issue #12): the pipeline's own steps on the simulated stars, as
/// `gluemap --config` runs them with `[local] backend = "synthetic"` and `[tracks] use =
/// ["virtual"]` (no images, so no SIFT and no deep tracks): each star simulated with depth, then
/// depth covisibility and virtual points (`process_star_depth`; the depth maps dropped), motion
/// averaging (`merge_stars`), virtual tracks and the augmented bundle adjustment with its outer
/// refinement rounds (`refine_components`, default `[bundle_adjustment]`).
fn augmented_ba(
    backend: &SyntheticBackend,
    stars: &[Star],
    similarity_init: StarScaleInit,
    virtual_weight: f64,
    seed: u64,
) {
    use gluemap_core::pipeline::config::PipelineConfig;
    use gluemap_core::scene::{CorrespondenceGraph, GraphImage};
    use gluemap_pipeline::progress::Progress;
    use gluemap_pipeline::refinement::{refine_components, star_scales_by_center, virtual_tracks_of_components};
    use gluemap_pipeline::star_depth::{process_star_depth, LocalStarResult};

    let gt = backend.source().reconstruction();
    let mut graph = CorrespondenceGraph { cameras: gt.cameras.clone(), ..Default::default() };
    for (&id, im) in &gt.images {
        graph.images.insert(
            id,
            GraphImage { image_id: id, name: im.name.clone(), camera_id: im.camera_id, keypoints: Vec::new() },
        );
    }
    let mut cfg = PipelineConfig::default();
    cfg.tracks.use_tracks = vec!["virtual".into()];
    cfg.bundle_adjustment.virtual_weight = virtual_weight;
    cfg.run.seed = seed;
    let t_all = Instant::now();

    let t = Instant::now();
    let results: Vec<(SimulatedStar, LocalStarResult)> = stars
        .par_iter()
        .map(|s| {
            let mut sim = backend.simulate_with(s, true).expect("simulate");
            let result = process_star_depth(sim.reconstruction.clone(), &graph, &cfg.local, seed);
            sim.reconstruction = result.reconstruction.clone();
            (sim, result)
        })
        .collect();
    let t_local = t.elapsed().as_secs_f64();
    let depth_covis = results.iter().filter(|(_, r)| r.depth_covisibility).count();
    let points: usize = results.iter().map(|(_, r)| r.virtual_points.len()).sum();
    let (sims, locals): (Vec<SimulatedStar>, Vec<LocalStarResult>) = results.into_iter().unzip();

    let t = Instant::now();
    let set = backend.to_star_set(&sims);
    drop(sims);
    let mut merge_options = MergeOptions::default();
    merge_options.similarity.initialization = similarity_init;
    merge_options.similarity.loss = gluemap_core::optim::loss::BuiltinLoss {
        kind: gluemap_core::optim::loss::LossKind::Huber,
        scale: cfg.motion_averaging.similarity_loss_scale,
    };
    let merged = merge_stars(&set, &merge_options).expect("merge");
    let t_merge = t.elapsed().as_secs_f64();
    let num_local_stars = set.stars.len();
    let scales = star_scales_by_center(&merged, &set, num_local_stars);
    let coarse: Vec<Reconstruction> = merged.components.iter().map(|c| c.reconstruction.clone()).collect();
    let rss_merge = peak_rss_mib();

    let t = Instant::now();
    let virtual_tracks = virtual_tracks_of_components(&coarse, &locals, &scales, &graph, &cfg);
    drop(locals);
    let t_tracks = t.elapsed().as_secs_f64();
    let (tracks, observations): (usize, usize) =
        virtual_tracks.iter().fold((0, 0), |(t, o), (_, s)| (t + s.tracks, o + s.observations));

    let t = Instant::now();
    let refined = refine_components(
        coarse.clone(),
        virtual_tracks,
        &graph,
        &cfg,
        &std::collections::BTreeSet::new(),
        Progress::hidden(),
    )
    .expect("refine");
    let t_refine = t.elapsed().as_secs_f64();
    let wall = t_all.elapsed().as_secs_f64();
    println!(
        "augmented: stars with depth {t_local:.1} s ({depth_covis} of {} with depth covisibility, {points} virtual points) | merge_stars {t_merge:.1} s ({} components) | virtual tracks {t_tracks:.1} s ({tracks} tracks, {observations} observations) | refinement {t_refine:.1} s | motion averaging + augmented BA {:.1} s, all {wall:.1} s | peak RSS {:.0} MiB (after the merge {rss_merge:.0} MiB)",
        stars.len(),
        coarse.len(),
        t_merge + t_tracks + t_refine,
        peak_rss_mib()
    );
    if let Some(c) = coarse.first() {
        print_model_errors("augmented: merged", c, gt, stars, seed);
    }
    if let Some(r) = refined.first() {
        println!(
            "augmented: refined largest model {} / {} images ({} models)",
            r.reconstruction.registered_image_ids().len(),
            gt.registered_image_ids().len(),
            refined.len()
        );
        if r.reconstruction.registered_image_ids().is_empty() {
            println!("augmented: refinement failed: {}", r.summary);
        }
        print_model_errors("augmented: refined", &r.reconstruction, gt, stars, seed);
    }
}
