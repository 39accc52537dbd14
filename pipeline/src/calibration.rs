//! View-graph calibration of the correspondence graph, run before the view graph is built
//! (COLMAP's global mapper / GLOMAP `CalibrateViewGraph`, reference-notes.md §17.1): the focal
//! length of every camera without a prior from the verified pairs
//! ([`gluemap_core::estimators::view_graph_calibration`]), then every pair touching a camera
//! whose focal length changed re-estimated as a calibrated pair with the new intrinsics
//! (essential-matrix LO-RANSAC on its inlier matches, `relative_pose_max_error_px`), so that
//! stars and tracks start from relative poses of the right camera.
//!
//! * Observations: `CALIBRATED` pairs give `F = K₂⁻ᵀ [t]ₓR K₁⁻¹` from their pose and the
//!   current intrinsics (GLOMAP recomputes `F` from `E` the same way); `UNCALIBRATED` pairs give
//!   their stored `F`; other configurations (planar, panoramic) say nothing about the focal
//!   length and are left out.
//! * Cameras with known intrinsics (`fixed`: `[features] camera_params` or database priors)
//!   and cameras with a prior focal length stay as they are.
//! * Re-estimation: a pair is kept with its new configuration, inliers, `F` and pose when it is
//!   valid with at least `relative_pose_min_inliers` inliers and `relative_pose_min_inlier_ratio`
//!   of its previous ones, and dropped otherwise (GLOMAP invalidates it). The RANSAC of pair
//!   `(a, b)` is seeded with `seed ^ pair_id(a, b)`, so the result is deterministic.

use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

use gluemap_core::estimators::view_graph_calibration::{
    calibrate_focal_lengths, FundamentalObservation, ViewGraphCalibrationOptions,
};
use gluemap_core::geometry::config::TwoViewGeometryConfig;
use gluemap_core::geometry::essential::essential_from_pose;
use gluemap_core::geometry::relative_pose::calibration_matrix;
use gluemap_core::geometry::two_view::{estimate_two_view_geometry, TwoViewGeometryOptions};
use gluemap_core::pipeline::config::ViewGraphConfig;
use gluemap_core::pipeline::stages::ImagePair;
use gluemap_core::scene::{Camera, CameraId, CorrespondenceGraph, PairGeometry, Reconstruction};
use gluemap_interop::database::pair_id_from_image_ids;
use rayon::prelude::*;

use crate::error::{PipelineError, ResultExt};

/// What the calibration did, for the report and the stage keys.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CalibrationSummary {
    /// (camera, focal length before, after) of every camera whose focal length was estimated.
    pub cameras: Vec<(CameraId, f64, f64)>,
    /// Cameras whose estimate was rejected (they keep their starting value), with the reason.
    pub rejected: Vec<(CameraId, String)>,
    pub observations: usize,
    pub inconsistent_pairs: usize,
    pub reestimated_pairs: usize,
    pub dropped_pairs: usize,
    pub seconds: f64,
}

impl CalibrationSummary {
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "cameras": self.cameras.iter().map(|(c, before, after)| serde_json::json!({
                "camera_id": c, "focal_length_before": before, "focal_length_after": after,
            })).collect::<Vec<_>>(),
            "rejected_cameras": self.rejected.iter().map(|(c, reason)| serde_json::json!({
                "camera_id": c, "reason": reason,
            })).collect::<Vec<_>>(),
            "observations": self.observations,
            "inconsistent_pairs": self.inconsistent_pairs,
            "reestimated_pairs": self.reestimated_pairs,
            "dropped_pairs": self.dropped_pairs,
            "seconds": self.seconds,
        })
    }
}

/// The fundamental matrix of a pair as calibration reads it (see the module documentation).
fn fundamental_of(graph: &CorrespondenceGraph, pair: &ImagePair, g: &PairGeometry) -> Option<FundamentalObservation> {
    let (c1, c2) = (graph.images.get(&pair.first)?.camera_id, graph.images.get(&pair.second)?.camera_id);
    // A damaged database can name a camera it lacks; such a pair says nothing here.
    let (cam1, cam2) = (graph.cameras.get(&c1)?, graph.cameras.get(&c2)?);
    let f = match g.config {
        TwoViewGeometryConfig::Calibrated => {
            let pose = g.cam2_from_cam1?;
            let e = essential_from_pose(&pose.rotation_matrix(), &pose.translation);
            let (k1, k2) = (calibration_matrix(cam1), calibration_matrix(cam2));
            k2.try_inverse()?.transpose() * e * k1.try_inverse()?
        }
        TwoViewGeometryConfig::Uncalibrated => g.fundamental?,
        _ => return None,
    };
    f.iter().all(|v| v.is_finite()).then_some(FundamentalObservation { camera1: c1, camera2: c2, f })
}

/// Calibrates `graph` in place (see the module documentation).
pub fn calibrate_view_graph(
    graph: &mut CorrespondenceGraph,
    fixed: &BTreeSet<CameraId>,
    config: &ViewGraphConfig,
    seed: u64,
) -> Result<CalibrationSummary, PipelineError> {
    let t = Instant::now();
    let mut summary = CalibrationSummary::default();
    let observations: Vec<FundamentalObservation> =
        graph.pairs.iter().filter_map(|(pair, g)| fundamental_of(graph, pair, g)).collect();
    summary.observations = observations.len();
    let result = calibrate_focal_lengths(&graph.cameras, fixed, &observations, &ViewGraphCalibrationOptions::default())
        .failed_in("view_graph")?;
    summary.inconsistent_pairs = result.num_inconsistent_pairs;
    summary.rejected = result.rejected.iter().map(|r| (r.camera_id, r.reason.clone())).collect();
    let focal_lengths: Vec<(CameraId, f64)> = result.focal_lengths.iter().map(|(&id, &f)| (id, f)).collect();
    set_focal_lengths(graph, &focal_lengths, config, seed, &mut summary);
    summary.seconds = t.elapsed().as_secs_f64();
    Ok(summary)
}

/// Gives each camera of `focal_lengths` its new focal length and re-estimates every valid pair
/// touching one that changed as a calibrated pair (see the module documentation); the changes
/// are recorded in `summary.cameras`. A camera the graph lacks is skipped.
fn set_focal_lengths(
    graph: &mut CorrespondenceGraph,
    focal_lengths: &[(CameraId, f64)],
    config: &ViewGraphConfig,
    seed: u64,
    summary: &mut CalibrationSummary,
) {
    let mut changed: BTreeSet<CameraId> = BTreeSet::new();
    for &(id, focal) in focal_lengths {
        let Some(camera) = graph.cameras.get_mut(&id) else { continue };
        let before = camera.mean_focal_length();
        if focal == before || !(focal.is_finite() && focal > 0.0) {
            continue;
        }
        for &i in camera.model.focal_length_idxs() {
            camera.params[i] = focal;
        }
        summary.cameras.push((id, before, focal));
        changed.insert(id);
    }
    if !changed.is_empty() {
        reestimate_relative_poses(graph, &changed, config, seed, summary);
    }
}

/// The cameras of `graph` whose focal length a refinement moved by at least the fraction
/// `min_change` of the graph's value, `|f_refined / f_graph − 1| ≥ min_change`, as (camera,
/// graph value, refined value). A camera's refined value is the one in the model with the most
/// registered images of it; cameras in `known` (fixed intrinsics), cameras no model holds and
/// cameras whose refined intrinsics are bogus (COLMAP's bounds, `refinement::has_bogus_intrinsics`)
/// are left out. Ascending camera id.
pub fn refined_focal_changes(
    graph: &CorrespondenceGraph,
    models: &[&Reconstruction],
    known: &BTreeSet<CameraId>,
    min_change: f64,
) -> Vec<(CameraId, f64, f64)> {
    let mut best: BTreeMap<CameraId, (usize, f64)> = BTreeMap::new();
    for rec in models {
        let mut images: BTreeMap<CameraId, usize> = BTreeMap::new();
        for id in rec.registered_image_ids() {
            if let Some(im) = rec.images.get(&id) {
                *images.entry(im.camera_id).or_default() += 1;
            }
        }
        for (camera_id, n) in images {
            let Some(camera) = rec.cameras.get(&camera_id) else { continue };
            if crate::refinement::has_bogus_intrinsics(camera) {
                continue; // not a value to start a second pass from
            }
            if best.get(&camera_id).is_none_or(|&(m, _)| n > m) {
                best.insert(camera_id, (n, camera.mean_focal_length()));
            }
        }
    }
    best.into_iter()
        .filter(|(id, _)| !known.contains(id))
        .filter_map(|(id, (_, refined))| {
            let before = graph.cameras.get(&id)?.mean_focal_length();
            let change = (refined / before - 1.0).abs();
            (change.is_finite() && change >= min_change).then_some((id, before, refined))
        })
        .collect()
}

/// Sets the refined focal lengths `changes` ([`refined_focal_changes`]) as the graph's values
/// and re-estimates the pairs of those cameras as calibrated pairs: the start of the pipeline's
/// second pass (`[bundle_adjustment] second_pass_min_focal_change`).
pub fn recalibrate_cameras(
    graph: &mut CorrespondenceGraph,
    changes: &[(CameraId, f64, f64)],
    config: &ViewGraphConfig,
    seed: u64,
) -> CalibrationSummary {
    let t = Instant::now();
    let mut summary = CalibrationSummary::default();
    let focal_lengths: Vec<(CameraId, f64)> = changes.iter().map(|&(id, _, refined)| (id, refined)).collect();
    set_focal_lengths(graph, &focal_lengths, config, seed, &mut summary);
    summary.seconds = t.elapsed().as_secs_f64();
    summary
}

/// Re-estimates every valid pair touching a camera of `changed` as a calibrated pair.
fn reestimate_relative_poses(
    graph: &mut CorrespondenceGraph,
    changed: &BTreeSet<CameraId>,
    config: &ViewGraphConfig,
    seed: u64,
    summary: &mut CalibrationSummary,
) {
    // The cameras as calibrated: their focal length is now a prior, so E is estimated.
    let calibrated = |c: &Camera| Camera { has_prior_focal_length: true, ..c.clone() };
    let mut options = TwoViewGeometryOptions {
        min_num_inliers: config.relative_pose_min_inliers as usize,
        compute_relative_pose: true,
        detect_watermark: false,
        ..TwoViewGeometryOptions::default()
    };
    options.ransac.max_error = config.relative_pose_max_error_px;
    let graph_ref = &*graph;
    let todo: Vec<ImagePair> = graph
        .pairs
        .iter()
        .filter(|(pair, g)| {
            g.config.is_valid()
                && [pair.first, pair.second]
                    .iter()
                    .any(|id| graph_ref.images.get(id).is_some_and(|im| changed.contains(&im.camera_id)))
        })
        .map(|(pair, _)| *pair)
        .collect();
    let updates: Vec<(ImagePair, Option<PairGeometry>)> = todo
        .par_iter()
        .filter_map(|pair| {
            let g = &graph_ref.pairs[pair];
            let (im1, im2) = (graph_ref.images.get(&pair.first)?, graph_ref.images.get(&pair.second)?);
            // A pair naming a camera the database lacks is left as it is.
            let (c1, c2) = (
                calibrated(graph_ref.cameras.get(&im1.camera_id)?),
                calibrated(graph_ref.cameras.get(&im2.camera_id)?),
            );
            let mut o = options.clone();
            o.ransac.random_seed = seed ^ pair_id_from_image_ids(pair.first, pair.second);
            let new = estimate_two_view_geometry(&c1, &im1.keypoints, &c2, &im2.keypoints, &g.inlier_matches, &o);
            let enough = new.inlier_matches.len() as f64
                >= config.relative_pose_min_inlier_ratio * g.inlier_matches.len() as f64
                && new.inlier_matches.len() >= config.relative_pose_min_inliers as usize;
            let kept = (new.config.is_valid() && enough && new.cam2_from_cam1.is_some()).then(|| PairGeometry {
                config: new.config,
                num_matches: g.num_matches,
                inlier_matches: new.inlier_matches,
                cam2_from_cam1: new.cam2_from_cam1,
                score: g.score,
                fundamental: new.f.or(g.fundamental),
            });
            Some((*pair, kept))
        })
        .collect();
    summary.reestimated_pairs = updates.len();
    for (pair, kept) in updates {
        match kept {
            Some(g) => {
                graph.pairs.insert(pair, g);
            }
            None => {
                graph.pairs.remove(&pair);
                summary.dropped_pairs += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gluemap_core::geometry::two_view::estimate_two_view_geometry;
    use gluemap_core::scene::{CameraModelId, GraphImage, Rigid3};
    use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::collections::BTreeMap;

    const TRUE_FOCAL: f64 = 500.0;

    /// `cam_from_world` of a camera at `centre` looking at `target`, rolled by `roll` radians.
    fn look_at(centre: Vector3<f64>, target: Vector3<f64>, roll: f64) -> Rigid3 {
        let z = (target - centre).normalize();
        let x = Vector3::y().cross(&z).normalize();
        let y = z.cross(&x);
        let r_world_from_cam = Matrix3::from_columns(&[x, y, z]);
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), roll)
            * Rotation3::from_matrix_unchecked(r_world_from_cam.transpose());
        let q = UnitQuaternion::from_rotation_matrix(&r);
        Rigid3::new(q, -(q * centre))
    }

    /// Eight images of a point cloud from directions that do not share one plane of optical
    /// axes (so `F` determines the focal length), verified as uncalibrated pairs with the
    /// default guess `1.2 · 640` for the focal length. Returns the graph and the true poses.
    fn scene() -> (CorrespondenceGraph, BTreeMap<u32, Rigid3>) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let points: Vec<Vector3<f64>> = (0..600)
            .map(|_| {
                Vector3::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0))
            })
            .collect();
        let truth = Camera::new(1, CameraModelId::SimplePinhole, TRUE_FOCAL, 640, 480);
        let mut graph = CorrespondenceGraph::default();
        graph.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 1.2 * 640.0, 640, 480));
        let mut poses = BTreeMap::new();
        for id in 1..=8u32 {
            let (az, el) = ((id as f64 * 9.0).to_radians(), ((id % 3) as f64 * 12.0 - 12.0).to_radians());
            let centre = 9.0 * Vector3::new(az.sin() * el.cos(), el.sin(), -az.cos() * el.cos());
            let target =
                Vector3::new(rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5));
            let pose = look_at(centre, target, rng.random_range(-0.2..0.2));
            let keypoints = points
                .iter()
                .map(|p| {
                    let x = truth.img_from_cam(&pose.transform_point(p)).unwrap_or(Vector2::new(f64::NAN, f64::NAN));
                    x + Vector2::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3))
                })
                .collect();
            graph.images.insert(id, GraphImage { image_id: id, name: format!("{id}.png"), camera_id: 1, keypoints });
            poses.insert(id, pose);
        }
        let inside = |p: &Vector2<f64>| p[0] > 0.0 && p[0] < 640.0 && p[1] > 0.0 && p[1] < 480.0;
        let guess = graph.cameras[&1].clone();
        for a in 1..=8u32 {
            for b in a + 1..=8 {
                let (ka, kb) = (&graph.images[&a].keypoints, &graph.images[&b].keypoints);
                let matches: Vec<[u32; 2]> = (0..points.len() as u32)
                    .filter(|&k| inside(&ka[k as usize]) && inside(&kb[k as usize]))
                    .map(|k| [k, k])
                    .collect();
                let options = TwoViewGeometryOptions { compute_relative_pose: true, ..Default::default() };
                let g = estimate_two_view_geometry(&guess, ka, &guess, kb, &matches, &options);
                assert_eq!(g.config, TwoViewGeometryConfig::Uncalibrated, "pair {a}-{b}");
                graph.pairs.insert(
                    ImagePair::new(a, b),
                    PairGeometry {
                        config: g.config,
                        num_matches: matches.len(),
                        inlier_matches: g.inlier_matches,
                        cam2_from_cam1: g.cam2_from_cam1,
                        score: 0.0,
                        fundamental: g.f,
                    },
                );
            }
        }
        (graph, poses)
    }

    /// Largest angle (degrees) between a pair's relative rotation and the true one.
    fn worst_rotation_error(graph: &CorrespondenceGraph, poses: &BTreeMap<u32, Rigid3>) -> f64 {
        graph
            .pairs
            .iter()
            .map(|(pair, g)| {
                let truth = poses[&pair.second] * poses[&pair.first].inverse();
                g.cam2_from_cam1.unwrap().rotation.angle_to(&truth.rotation).to_degrees()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn a_wrong_focal_guess_is_calibrated_and_the_relative_poses_reestimated() {
        let (mut graph, poses) = scene();
        let before = worst_rotation_error(&graph, &poses);
        let s = calibrate_view_graph(&mut graph, &BTreeSet::new(), &ViewGraphConfig::default(), 0).unwrap();
        let focal = graph.cameras[&1].mean_focal_length();
        assert!((focal - TRUE_FOCAL).abs() < 0.02 * TRUE_FOCAL, "focal {focal}, true {TRUE_FOCAL}: {s:?}");
        assert_eq!(s.cameras.len(), 1);
        assert_eq!(s.reestimated_pairs, 28);
        assert!(graph.pairs.values().all(|g| g.config == TwoViewGeometryConfig::Calibrated));
        let after = worst_rotation_error(&graph, &poses);
        assert!(after < 0.5 * before && after < 0.3, "relative rotation error {before}° -> {after}°");
    }

    #[test]
    fn a_pair_naming_a_missing_camera_is_left_as_it_is() {
        // A damaged database: image 9's camera 7 does not exist. Its pairs are neither
        // observations nor re-estimated, and nothing panics.
        let (mut graph, _) = scene();
        let mut image = graph.images[&2].clone();
        (image.image_id, image.camera_id) = (9, 7);
        graph.images.insert(9, image);
        let pair = graph.pairs[&ImagePair::new(1, 2)].clone();
        assert_eq!(pair.config, TwoViewGeometryConfig::Uncalibrated);
        graph.pairs.insert(ImagePair::new(1, 9), pair.clone());
        let s = calibrate_view_graph(&mut graph, &BTreeSet::new(), &ViewGraphConfig::default(), 0).unwrap();
        assert_eq!((s.observations, s.reestimated_pairs), (28, 28));
        assert_eq!(graph.pairs[&ImagePair::new(1, 9)], pair);
    }

    /// A model holding `n` images of each `(camera, focal)`: image ids from `first_id`.
    fn model(cameras: &[(CameraId, f64, usize)], first_id: u32) -> Reconstruction {
        let mut rec = Reconstruction::new();
        let mut id = first_id;
        for &(camera_id, focal, n) in cameras {
            rec.cameras.insert(camera_id, Camera::new(camera_id, CameraModelId::SimpleRadial, focal, 640, 480));
            for _ in 0..n {
                let image = gluemap_core::scene::Image {
                    image_id: id,
                    name: format!("{id}.png"),
                    camera_id,
                    frame_id: 0,
                    points2d: Vec::new(),
                };
                rec.add_image_with_trivial_frame(image, Some(Rigid3::identity()));
                id += 1;
            }
        }
        rec
    }

    #[test]
    fn a_bogus_refined_focal_length_starts_no_second_pass() {
        let mut graph = CorrespondenceGraph::default();
        graph.cameras.insert(1, Camera::new(1, CameraModelId::SimpleRadial, 768.0, 640, 480));
        // mast3r_nle_tower at 800 px: the refinement drove the focal length to an affine camera.
        let drifted = model(&[(1, 1_237_689.6, 4)], 1);
        assert!(refined_focal_changes(&graph, &[&drifted], &BTreeSet::new(), 0.2).is_empty());
        let credible = model(&[(1, 1_500.0, 4)], 1);
        assert_eq!(refined_focal_changes(&graph, &[&credible], &BTreeSet::new(), 0.2), vec![(1, 768.0, 1500.0)]);
    }

    #[test]
    fn refined_focal_changes_take_the_model_with_most_images_and_skip_known_cameras() {
        let mut graph = CorrespondenceGraph::default();
        for id in [1, 2, 3] {
            graph.cameras.insert(id, Camera::new(id, CameraModelId::SimpleRadial, 768.0, 640, 480));
        }
        // Camera 1: 1,500 px in the 6-image model, 700 px in the 2-image one. Camera 2 moved by
        // 4 %, camera 3 by 30 % but is known.
        let large = model(&[(1, 1500.0, 6), (2, 800.0, 3), (3, 1000.0, 3)], 1);
        let small = model(&[(1, 700.0, 2)], 100);
        let changes = refined_focal_changes(&graph, &[&small, &large], &BTreeSet::from([3]), 0.2);
        assert_eq!(changes, vec![(1, 768.0, 1500.0)]);
        // Camera 3 is found once nothing is known; nothing at all above 100 %.
        let changes = refined_focal_changes(&graph, &[&large, &small], &BTreeSet::new(), 0.2);
        assert_eq!(changes.iter().map(|c| c.0).collect::<Vec<_>>(), vec![1, 3]);
        assert!(refined_focal_changes(&graph, &[&large, &small], &BTreeSet::new(), 1.0).is_empty());
    }

    #[test]
    fn recalibrating_to_the_refined_focal_reestimates_the_pairs_as_calibrated() {
        // The pairs were verified with the guess 768 px; the truth is 500.
        let (mut graph, poses) = scene();
        let before = worst_rotation_error(&graph, &poses);
        let s = recalibrate_cameras(&mut graph, &[(1, 768.0, TRUE_FOCAL)], &ViewGraphConfig::default(), 0);
        assert_eq!(s.cameras, vec![(1, 768.0, TRUE_FOCAL)]);
        assert_eq!(graph.cameras[&1].mean_focal_length(), TRUE_FOCAL);
        assert_eq!((s.reestimated_pairs, s.dropped_pairs), (28, 0));
        assert!(graph.pairs.values().all(|g| g.config == TwoViewGeometryConfig::Calibrated));
        let after = worst_rotation_error(&graph, &poses);
        assert!(after < 0.5 * before && after < 0.3, "relative rotation error {before}° -> {after}°");
        // A camera the graph lacks, or a focal length that is not a positive number, changes nothing.
        let original = graph.clone();
        let s =
            recalibrate_cameras(&mut graph, &[(9, 768.0, 600.0), (1, 500.0, f64::NAN)], &ViewGraphConfig::default(), 0);
        assert!(s.cameras.is_empty() && s.reestimated_pairs == 0);
        assert_eq!(graph, original);
    }

    #[test]
    fn known_cameras_are_left_alone() {
        let (mut graph, _) = scene();
        let original = graph.clone();
        let s = calibrate_view_graph(&mut graph, &BTreeSet::from([1]), &ViewGraphConfig::default(), 0).unwrap();
        assert!(s.cameras.is_empty() && s.reestimated_pairs == 0);
        assert_eq!(graph, original);
    }
}
