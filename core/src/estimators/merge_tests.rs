//! End-to-end tests of the star merge on synthetic star sets, scored with [`crate::eval`].

use nalgebra::Vector3;

use super::motion_averaging::{merge_stars, BaselineFrame, DropReason, MergeOptions, MergeResult};
use super::star_simulation::{grid_scene, ring_scene, simulate_stars, StarSimulationOptions};
use crate::eval::{evaluate, Protocol};
use crate::scene::{Reconstruction, Rigid3};

/// Largest relative-rotation error (degrees) over all pairs of images of `est` (matched by name).
fn max_pair_rotation_error(gt: &Reconstruction, est: &Reconstruction) -> f64 {
    let by_name = gt.image_ids_by_name();
    let poses: Vec<(Rigid3, Rigid3)> = est
        .images
        .values()
        .filter_map(|im| Some((gt.cam_from_world(*by_name.get(im.name.as_str())?)?, est.cam_from_world(im.image_id)?)))
        .collect();
    let mut worst: f64 = 0.0;
    for a in 0..poses.len() {
        for b in a + 1..poses.len() {
            let rg = poses[b].0.rotation * poses[a].0.rotation.inverse();
            let re = poses[b].1.rotation * poses[a].1.rotation.inverse();
            worst = worst.max(rg.angle_to(&re).to_degrees());
        }
    }
    worst
}

fn merge(
    sim_opts: &StarSimulationOptions,
    gt: &Reconstruction,
    opts: &MergeOptions,
) -> (MergeResult, super::SimulatedStars) {
    let sim = simulate_stars(gt, sim_opts).unwrap();
    (merge_stars(&sim.stars, opts).unwrap(), sim)
}

#[test]
fn noise_free_stars_are_recovered_exactly() {
    for (name, gt) in [("ring", ring_scene(60, 11)), ("grid", grid_scene(64, 12))] {
        for frame in [BaselineFrame::StarMean, BaselineFrame::Member] {
            let opts = MergeOptions { baseline_frame: frame, ..Default::default() };
            let (res, sim) =
                merge(&StarSimulationOptions { max_neighbors: 10, seed: 5, ..Default::default() }, &gt, &opts);
            assert_eq!(res.components.len(), 1, "{name}");
            assert!(res.dropped_images.is_empty(), "{name}: {:?}", res.dropped_images);
            let comp = &res.components[0];
            let est = &comp.reconstruction;
            assert_eq!(est.images.len(), gt.images.len());
            let rot = max_pair_rotation_error(&gt, est);
            assert!(rot < 1e-6, "{name} {frame:?}: max rotation error {rot}°");
            let report = evaluate(&gt, est, Protocol::Colmap, &[1.0]).unwrap();
            let auc1 = report.auc_at(1.0).unwrap();
            assert!(auc1 > 100.0 - 1e-6, "{name} {frame:?}: AUC@1 = {auc1}");
            // Per-star scales up to the gauge: s_l / s_l^true is the same for every star.
            let ratio = comp.star_scales[&0] / sim.scales[0];
            for (&l, &s) in &comp.star_scales {
                assert!(
                    (s / sim.scales[l] / ratio - 1.0).abs() < 1e-8,
                    "{name}: star {l} scale {s} vs {}",
                    sim.scales[l]
                );
            }
            assert_eq!(comp.star_scales.len(), sim.scales.len());
            assert!((comp.star_scales[&comp.gauge_star] - 1.0).abs() < 1e-12);
            assert!((comp.depth_scale(0).unwrap() * comp.star_scales[&0] - 1.0).abs() < 1e-12);
        }
    }
}

/// The robustness target: 200 images, 25 neighbours, 1° rotation noise, 2° direction
/// noise, 10 % outlier stars. Prints the numbers reported in bench/motion_averaging/README.md.
#[test]
fn noisy_stars_with_outliers_meet_the_auc_target() {
    let gt = ring_scene(200, 21);
    let sim_opts = StarSimulationOptions {
        rotation_noise_deg: 1.0,
        direction_noise_deg: 2.0,
        outlier_star_fraction: 0.1,
        seed: 1,
        ..Default::default()
    };
    let (res, sim) = merge(&sim_opts, &gt, &MergeOptions::default());
    assert_eq!(sim.outlier_stars.len(), 20);
    assert_eq!(res.components.len(), 1, "dropped: {:?}", res.dropped_images);
    let est = &res.components[0].reconstruction;
    let report = evaluate(&gt, est, Protocol::Colmap, &[1.0, 3.0, 5.0]).unwrap();
    let (a1, a3, a5) = (report.auc_at(1.0).unwrap(), report.auc_at(3.0).unwrap(), report.auc_at(5.0).unwrap());
    let med = report.median_rotation_error_deg.unwrap();
    eprintln!(
        "noisy 200-image ring: registered {}/{}, median rotation error {med:.3}°, median translation error {:.3}°, AUC@1/3/5 = {a1:.2} / {a3:.2} / {a5:.2}; stats {:?}",
        report.registered,
        report.total,
        report.median_translation_error_deg.unwrap(),
        res.stats
    );
    assert_eq!(report.registered, 200);
    assert!(a3 >= 90.0, "AUC@3 = {a3}");
    assert!(med < 0.5, "median rotation error {med}°");
    // Scales of the inlier stars, up to the gauge: |log(s / s_true) − median| small.
    let comp = &res.components[0];
    let mut logs: Vec<f64> = comp
        .star_scales
        .iter()
        .filter(|(l, _)| !sim.outlier_stars.contains(l))
        .map(|(&l, &s)| (s / sim.scales[l]).ln())
        .collect();
    assert_eq!(logs.len(), 180);
    logs.sort_by(|a, b| a.total_cmp(b));
    let m = logs[logs.len() / 2];
    let mut dev: Vec<f64> = logs.iter().map(|x| (x - m).abs()).collect();
    dev.sort_by(|a, b| a.total_cmp(b));
    eprintln!("star scales: median |log ratio deviation| {:.4}, max {:.4}", dev[dev.len() / 2], dev[dev.len() - 1]);
    assert!(dev[dev.len() / 2] < 0.02 && dev[dev.len() - 1] < 0.2, "scale deviations {dev:?}");
}

#[test]
fn two_way_check_drops_inconsistent_pairs() {
    let gt = ring_scene(40, 4);
    let sim_opts =
        StarSimulationOptions { max_neighbors: 8, outlier_star_fraction: 0.1, seed: 2, ..Default::default() };
    let opts = MergeOptions { two_way_check_deg: Some((10.0, 30.0)), ..Default::default() };
    let (res, sim) = merge(&sim_opts, &gt, &opts);
    assert_eq!(sim.outlier_stars.len(), 4);
    assert!(res.stats.two_way_rejected >= 2 * 4 * 6, "rejected {}", res.stats.two_way_rejected);
    let (plain, _) = merge(&sim_opts, &gt, &MergeOptions::default());
    assert_eq!(plain.stats.two_way_rejected, 0);
    assert_eq!(plain.components[0].reconstruction.images.len(), 40);
}

#[test]
fn disconnected_input_gives_one_model_per_component() {
    // Two rings far apart (separate star sets merged into one), plus a 2-image island.
    let a = ring_scene(30, 1);
    let b = ring_scene(24, 2);
    let mut gt = a.clone();
    for (id, im) in &b.images {
        let mut im = im.clone();
        let new_id = id + 1000;
        im.image_id = new_id;
        im.name = format!("b_{}", im.name);
        let pose = b.cam_from_world(*id).unwrap();
        let shifted = Rigid3::new(pose.rotation, pose.translation - pose.rotation * Vector3::new(0.0, 0.0, 100.0));
        gt.add_image_with_trivial_frame(im, Some(shifted));
    }
    let opts = StarSimulationOptions { max_neighbors: 8, seed: 3, ..Default::default() };
    let mut sim = simulate_stars(&gt, &opts).unwrap();
    // An island: two images that only see each other.
    let island = [5000u32, 5001];
    for &id in &island {
        sim.stars.images.insert(id, super::StarImage { image_id: id, name: format!("island_{id}"), camera_id: 1 });
    }
    let rel = Rigid3::new(nalgebra::UnitQuaternion::identity(), Vector3::new(-1.0, 0.0, 0.0));
    let view = |id, pose| super::StarView {
        image_id: id,
        cam_from_star: pose,
        overlap: 0.9,
        intrinsics: None,
        triangulation_angle_deg: Some(10.0),
    };
    sim.stars
        .stars
        .push(super::LocalStar { views: vec![view(5000, Rigid3::identity()), view(5001, rel)], points: vec![] });
    // And an image without any star.
    sim.stars.images.insert(6000, super::StarImage { image_id: 6000, name: "lonely".into(), camera_id: 1 });

    let res = merge_stars(&sim.stars, &MergeOptions::default()).unwrap();
    assert_eq!(res.components.len(), 2);
    assert_eq!(res.components[0].reconstruction.images.len(), 30);
    assert_eq!(res.components[1].reconstruction.images.len(), 24);
    for comp in &res.components {
        let rot = max_pair_rotation_error(&gt, &comp.reconstruction);
        assert!(rot < 1e-6, "rotation error {rot}");
        let report = evaluate(&gt, &comp.reconstruction, Protocol::Vggt, &[1.0]).unwrap();
        assert!(report.auc_at(1.0).unwrap() > 99.99);
    }
    let mut dropped = res.dropped_images.clone();
    dropped.sort_by_key(|d| d.0);
    assert_eq!(
        dropped,
        vec![(5000, DropReason::RotationComponent), (5001, DropReason::RotationComponent), (6000, DropReason::NoEdges)]
    );
}

/// A star whose edges are all below the triangulation-angle gate gets no residuals but still a
/// scale (from the solved centres), consistent with the others up to the gauge.
#[test]
fn gated_star_still_gets_its_scale() {
    let gt = ring_scene(30, 6);
    let mut sim =
        simulate_stars(&gt, &StarSimulationOptions { max_neighbors: 8, seed: 9, ..Default::default() }).unwrap();
    for v in sim.stars.stars[4].views.iter_mut().skip(1) {
        v.triangulation_angle_deg = Some(0.5);
    }
    let res = merge_stars(&sim.stars, &MergeOptions::default()).unwrap();
    assert_eq!(res.stats.triangulation_gated, 8);
    let comp = &res.components[0];
    assert_eq!(comp.reconstruction.images.len(), 30);
    let ratio = comp.star_scales[&0] / sim.scales[0];
    let s4 = comp.star_scales[&4] / sim.scales[4];
    assert!((s4 / ratio - 1.0).abs() < 1e-8, "gated star scale off by {}", s4 / ratio);
}
