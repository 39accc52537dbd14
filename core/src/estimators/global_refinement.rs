//! Global refinement: from motion-averaged poses to a finished sparse model — what COLMAP /
//! GLOMAP's `GlobalMapper` does after global positioning (GLOMAP's `IterativeBundleAdjustment`
//! and `IterativeRetriangulateAndRefine`, COLMAP's `IncrementalMapper::IterativeGlobalRefinement`
//! with the `IncrementalTriangulator` and `ObservationManager` filters; reference-notes.md §17.2–§17.4).
//!
//! # Input
//!
//! A [`Reconstruction`] with cameras, rigs, frames and registered images (poses from rotation +
//! similarity averaging, approximately right) and the [`CorrespondenceGraph`] with keypoints and
//! verified inlier matches. Existing 3D points are discarded; every image's `points2d` is
//! replaced by its keypoints (point2D index = keypoint index, as in COLMAP models).
//!
//! # Algorithm ([`refine_reconstruction`])
//!
//! 1. **Tracks** by union-find over the inlier matches of the registered images
//!    ([`super::tracks::build_tracks`]; conflicting tracks are split there).
//! 2. **Round 0 triangulation** at the motion-averaging poses: every track by a RANSAC over
//!    observation pairs ([`triangulate_robust`], COLMAP's `EstimateTriangulation`) with the
//!    **angular** residual `∠(x̂_obs, R X + t) ≤ create_max_angle_error_deg` (COLMAP's
//!    `create_max_angle_error`, 2°; an angle, because approximate poses make pixel errors scale
//!    with the focal length), positive depth, and a largest pairwise triangulation angle
//!    `≥ min_triangulation_angle_deg`.
//! 3. **Rounds** `r = 0, 1, …, num_rounds − 1` (COLMAP's `IterativeGlobalRefinement`): bundle
//!    adjustment (robust `loss`, focal + extra parameters refined, principal point fixed by
//!    default, gauge `TwoCamsFromWorld`; points with tracks shorter than `ba_min_track_length`
//!    stay out of it and are re-estimated at the adjusted cameras), then the filters with the decreasing threshold
//!    `τ_r = max(1, filter_scale_start − r) · max_reprojection_error_px` (GLOMAP's
//!    `max(1, 3 − ite)` schedule, here in pixels): observations with error `> τ_r` or negative
//!    depth are removed, a point left with < 2 observations is deleted
//!    (`FilterPoints3DWithLargeReprojectionError`), and a point whose largest pairwise
//!    triangulation angle is `< min_triangulation_angle_deg` is deleted
//!    (`FilterPoints3DWithSmallTriangulationAngle`). Then, with the better poses:
//!    **re-triangulation** of every track without a point (pixel residual `≤ τ_r`),
//!    **completion** of every point with the track observations it lacks whose error is
//!    `≤ τ_r` (`IncrementalTriangulator::Complete`), and **merging** of points whose tracks a
//!    refused (conflicting) match linked when the merged point reprojects within
//!    `merge_max_reprojection_error_px` in every view (`MergeAllTracks`). The loop stops when
//!    the number of changed observations is below `max_refinement_change × observations`
//!    (COLMAP's `ba_global_max_refinement_change`) after at least two rounds, or after
//!    `num_rounds`.
//! 4. **De-registration**: a frame all of whose images keep fewer than
//!    `min_num_observations_per_image` observations is de-registered, its observations removed
//!    (repeated until stable, since removals can starve other images); every such image is listed
//!    in [`RefinementSummary::deregistered_images`] with the reason.
//! 5. **Final** re-triangulation/completion/merge at `max_reprojection_error_px`, then bundle
//!    adjustment + filter (at `max_reprojection_error_px` and the triangulation angle) +
//!    de-registration check, repeated while the filter removes observations (at most
//!    [`MAX_FINAL_BA`] solves): an outlier inside the last solve pulls the solution even under
//!    the robust loss (measured on a noise-free scene: 0.008° relative-rotation error with one
//!    5 px outlier in the last solve). Each point's `error` is its mean reprojection error (pixels) and its
//!    `color` is `[128, 128, 128]` (the graph has no image colours; the caller may recolour).
//!
//! The model stays in the gauge of the input (the bundle adjustment fixes the first frame and
//! one coordinate of the second, COLMAP's `TwoCamsFromWorld`); no normalization.
//!
//! # Determinism
//!
//! Ordered maps everywhere; per-track work runs in parallel (rayon) but each result depends
//! only on its track (RANSAC seeded by the track index) and is applied sequentially in track
//! order; point ids are assigned in creation order. Same input and the same number of threads
//! → bit-identical output. The bundle adjuster's parallel reductions depend on the number of
//! threads, so runs with different `num_threads` agree only to rounding (measured: they differ
//! in the last bits).

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0)` also rejects NaN

use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::tracks::{build_tracks, TrackError, TrackOptions, TrackSet, TrackStats};
use crate::geometry::triangulation::{
    check_point, triangulate_multi_view, triangulate_two_view, triangulation_angle, Observation, TriangulationChecks,
};
use crate::optim::bundle_adjustment::{BaError, BundleAdjustmentOptions, Gauge, IntrinsicsRefinement, VirtualTrack};
use crate::optim::lm::SolverOptions;
use crate::optim::loss::{BuiltinLoss, LossKind};
use crate::optim::point_refinement::bundle_adjust_and_place_short_tracks;
use crate::scene::{
    Camera, CameraId, CorrespondenceGraph, ImageId, Point2D, Point3D, Point3DId, Reconstruction, Rigid3, TrackElement,
};

/// Most bundle adjustments of the final stage (each followed by the filter; the next runs only
/// when the filter removed observations).
pub const MAX_FINAL_BA: usize = 3;

/// Options of [`refine_reconstruction`].
#[derive(Debug, Clone)]
pub struct GlobalRefinementOptions {
    /// Track building (pairs with ≥ 15 inliers, tracks of ≥ 2 images, see [`TrackOptions`]).
    pub tracks: TrackOptions,
    /// Final reprojection-error threshold of the filters (pixels; COLMAP's mapper
    /// `filter_max_reproj_error = 4`). Round `r` filters at `max(1, filter_scale_start − r)` times it.
    pub max_reprojection_error_px: f64,
    /// First-round multiplier of the filter threshold (GLOMAP's `max(1, 3 − ite)`: 3).
    pub filter_scale_start: f64,
    /// Smallest largest-pairwise triangulation angle of a point (degrees; COLMAP's
    /// `IncrementalTriangulator::Options::min_angle` / mapper `filter_min_tri_angle`, 1.5°).
    pub min_triangulation_angle_deg: f64,
    /// Angular error allowed when creating points at the input poses (degrees; COLMAP's
    /// `create_max_angle_error`, 2°).
    pub create_max_angle_error_deg: f64,
    /// A merged point must reproject within this in every view (pixels; COLMAP's
    /// `merge_max_reproj_error`, 4 px).
    pub merge_max_reprojection_error_px: f64,
    /// RANSAC trials cap (observation pairs are enumerated exhaustively when there are at most
    /// this many, i.e. tracks of up to 20 observations; longer tracks are sampled).
    pub ransac_max_trials: usize,
    /// Confidence `p` of the adaptive RANSAC stop `N = log(1 − p) / log(1 − w²)` (0.999).
    pub ransac_confidence: f64,
    /// Refinement rounds (BA + filter + re-triangulate/complete/merge), COLMAP's
    /// `ba_global_max_refinements = 5`.
    pub num_rounds: usize,
    /// Stop early when changed observations / observations falls below this (COLMAP's
    /// `ba_global_max_refinement_change = 0.0005`).
    pub max_refinement_change: f64,
    /// Bundle-adjustment iterations per solve (GLOMAP's and GLUEMAP's 200 is for one long solve;
    /// with several rounds 100, COLMAP's default).
    pub ba_max_iterations: usize,
    /// Solver options of every bundle adjustment (`max_num_iterations` is overridden by
    /// [`Self::ba_max_iterations`]). Default: Ceres' stock `Solver::Options()` (function
    /// tolerance 1e-6, gradient 1e-10, parameter 1e-8), what GLUEMAP's BA solve uses
    /// (reference-notes.md §17.4); COLMAP's [`SolverOptions::colmap_bundle_adjustment`]
    /// (function tolerance 0) reaches the same optimum on the tests with 3–10× more iterations.
    pub ba_solver: SolverOptions,
    /// Points with shorter tracks stay out of every bundle adjustment and are re-estimated at
    /// the adjusted cameras afterwards (`optim::point_refinement`): GLOMAP's
    /// `BundleAdjusterOptions::min_num_view_per_track = 3`. A two-view track cannot be checked
    /// by a third view, so an epipolar-consistent wrong match (a specular highlight, a
    /// repeated texture) pulls the poses unopposed. 0 or 2 = every track adjusts the poses
    /// (GLUEMAP's `min_track_length = 2`, whose BA has deep and virtual tracks besides).
    pub ba_min_track_length: usize,
    /// Robust loss of the bundle adjustment (GLUEMAP / GLOMAP: Huber with scale 1 px).
    pub loss: BuiltinLoss,
    /// Intrinsics refinement (COLMAP defaults: focal and extra parameters yes, principal point no).
    pub refine_focal_length: bool,
    pub refine_extra_params: bool,
    pub refine_principal_point: bool,
    /// Cameras whose intrinsics are known and stay fixed.
    pub constant_cameras: BTreeSet<CameraId>,
    /// Per-camera override of the three `refine_*` flags (e.g. the principal point of a camera
    /// shared by many images), passed to the bundle adjuster.
    pub camera_refinement: BTreeMap<CameraId, IntrinsicsRefinement>,
    /// A frame all of whose images end with fewer observations is de-registered (10).
    pub min_num_observations_per_image: usize,
    /// Worker threads (None: rayon's global pool).
    pub num_threads: Option<usize>,
    /// Seed of the per-track RANSAC (combined with the track index).
    pub seed: u64,
    /// Robust loss of virtual observations (GLUEMAP: Ceres' `ArctanLoss(5)`, i.e. `a = √5` px
    /// here, see `optim::loss`).
    pub virtual_loss: BuiltinLoss,
    /// Weight of every virtual residual block (`BundleAdjustmentOptions::virtual_weight`).
    pub virtual_weight: f64,
    /// Virtual observations whose ray is within this angle of the image plane are skipped (5°).
    pub virtual_min_angle_deg: f64,
}

impl Default for GlobalRefinementOptions {
    fn default() -> Self {
        Self {
            tracks: TrackOptions::default(),
            max_reprojection_error_px: 4.0,
            filter_scale_start: 3.0,
            min_triangulation_angle_deg: 1.5,
            create_max_angle_error_deg: 2.0,
            merge_max_reprojection_error_px: 4.0,
            ransac_max_trials: 200,
            ransac_confidence: 0.999,
            num_rounds: 5,
            max_refinement_change: 0.0005,
            ba_max_iterations: 100,
            ba_solver: SolverOptions::default(),
            ba_min_track_length: 3,
            loss: BuiltinLoss { kind: LossKind::Huber, scale: 1.0 },
            refine_focal_length: true,
            refine_extra_params: true,
            refine_principal_point: false,
            constant_cameras: BTreeSet::new(),
            camera_refinement: BTreeMap::new(),
            min_num_observations_per_image: 10,
            num_threads: None,
            seed: 0,
            virtual_loss: BuiltinLoss { kind: LossKind::Arctan, scale: 5f64.sqrt() },
            virtual_weight: 1.0,
            virtual_min_angle_deg: 5.0,
        }
    }
}

/// What one round (or the final stage) did. Counts after the round unless named otherwise.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RoundSummary {
    /// Round number; the final stage has `round = num_rounds_run`.
    pub round: usize,
    /// Filter threshold of this round (pixels).
    pub reprojection_threshold_px: f64,
    pub num_tracks: usize,
    /// Points created (triangulated / re-triangulated) before the bundle adjustment.
    pub num_created_points: usize,
    /// Observations added to existing points (completion).
    pub num_completed_observations: usize,
    /// Points merged into others.
    pub num_merged_points: usize,
    /// Observations removed by the reprojection and angle filters (including those of deleted points).
    pub num_filtered_observations: usize,
    /// Points deleted by the triangulation-angle filter.
    pub num_filtered_small_angle_points: usize,
    pub num_points: usize,
    pub num_observations: usize,
    pub mean_track_length: f64,
    /// Mean reprojection error over all observations (pixels).
    pub mean_reprojection_error_px: f64,
    pub ba_iterations: usize,
    pub ba_initial_rms_px: f64,
    pub ba_final_rms_px: f64,
    /// Time in the bundle adjustment (seconds; the rest of `wall_time_s` is triangulation,
    /// filtering, completion and merging).
    pub ba_time_s: f64,
    /// Virtual observations after the round, and those its filter removed.
    pub num_virtual_observations: usize,
    pub num_filtered_virtual_observations: usize,
    pub wall_time_s: f64,
}

/// Why an image was de-registered.
#[derive(Debug, Clone, PartialEq)]
pub enum DeregistrationReason {
    /// Fewer than `min_num_observations_per_image` observations survived.
    TooFewObservations { num_observations: usize, min_required: usize },
}

/// An image the refinement de-registered (its frame's pose was removed).
#[derive(Debug, Clone, PartialEq)]
pub struct DeregisteredImage {
    pub image_id: ImageId,
    pub name: String,
    pub reason: DeregistrationReason,
}

/// What [`refine_reconstruction`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RefinementSummary {
    pub track_stats: TrackStats,
    /// The rounds, then the final stage as the last entry.
    pub rounds: Vec<RoundSummary>,
    /// Whether the loop stopped on `max_refinement_change` (not on `num_rounds`).
    pub converged: bool,
    pub deregistered_images: Vec<DeregisteredImage>,
    pub num_registered_images: usize,
    pub num_points: usize,
    pub num_observations: usize,
    pub mean_track_length: f64,
    pub mean_reprojection_error_px: f64,
    /// Tracks with a 3D point at the end / all tracks.
    pub fraction_tracks_triangulated: f64,
    /// Virtual tracks and observations at the end (augmented bundle adjustment).
    pub num_virtual_tracks: usize,
    pub num_virtual_observations: usize,
    pub total_time_s: f64,
}

impl RefinementSummary {
    /// One line per round and a total, for logs.
    pub fn lines(&self) -> Vec<String> {
        let mut out: Vec<String> = self
            .rounds
            .iter()
            .map(|r| {
                format!(
                    "round={} tau_px={:.2} created={} completed={} merged={} filtered_obs={} small_angle={} points={} obs={} virtual_obs={} filtered_virtual={} track_len={:.2} mean_err_px={:.3} ba_iter={} ba_rms={:.3}->{:.3} ba_time_s={:.2} time_s={:.2}",
                    r.round, r.reprojection_threshold_px, r.num_created_points, r.num_completed_observations,
                    r.num_merged_points, r.num_filtered_observations, r.num_filtered_small_angle_points, r.num_points,
                    r.num_observations, r.num_virtual_observations, r.num_filtered_virtual_observations,
                    r.mean_track_length, r.mean_reprojection_error_px, r.ba_iterations,
                    r.ba_initial_rms_px, r.ba_final_rms_px, r.ba_time_s, r.wall_time_s
                )
            })
            .collect();
        out.push(format!(
            "total: images={} deregistered={} points={} obs={} track_len={:.2} mean_err_px={:.3} tracks_triangulated={:.3} converged={} time_s={:.2}",
            self.num_registered_images,
            self.deregistered_images.len(),
            self.num_points,
            self.num_observations,
            self.mean_track_length,
            self.mean_reprojection_error_px,
            self.fraction_tracks_triangulated,
            self.converged,
            self.total_time_s
        ));
        out
    }
}

/// Why the refinement failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RefinementError {
    #[error("global refinement: invalid options: {0}")]
    InvalidOptions(String),
    #[error("global refinement: registered image {0} is not in the correspondence graph")]
    ImageNotInGraph(ImageId),
    #[error("global refinement: the reconstruction is inconsistent: {0}")]
    InvalidReconstruction(String),
    #[error("global refinement: fewer than two registered images")]
    TooFewImages,
    #[error("global refinement: no track could be triangulated ({num_tracks} tracks)")]
    NothingTriangulated { num_tracks: usize },
    #[error("global refinement: tracks: {0}")]
    Tracks(#[from] TrackError),
    #[error("global refinement: {0}")]
    BundleAdjustment(#[from] BaError),
    #[error("global refinement: failed to create a thread pool: {0}")]
    ThreadPool(String),
}

/// The residual a triangulation hypothesis is scored with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TriangulationResidual {
    /// Angle (radians) between the observed ray and the ray to the point (COLMAP's
    /// `TriangulationEstimator::ResidualType::ANGULAR_ERROR`).
    Angular { max_rad: f64 },
    /// Reprojection error (pixels, COLMAP's `REPROJECTION_ERROR`).
    Pixel { max_px: f64 },
}

/// One observation as the triangulation sees it.
#[derive(Debug, Clone, Copy)]
pub struct TriangulationInput<'a> {
    pub cam_from_world: &'a Rigid3,
    pub center: Vector3<f64>,
    pub camera: &'a Camera,
    /// Observed pixel (COLMAP convention).
    pub xy: Vector2<f64>,
    /// Normalized image coordinates of `xy` (undistorted, `z = 1`).
    pub normalized: Vector2<f64>,
}

/// The residual of one observation, `None` for a point at or behind the camera (or failing projection).
fn residual(obs: &TriangulationInput<'_>, x: &Vector3<f64>, kind: TriangulationResidual) -> Option<f64> {
    let p = obs.cam_from_world.transform_point(x);
    if !(p.z > f64::EPSILON) {
        return None;
    }
    match kind {
        TriangulationResidual::Angular { .. } => {
            let ray = Vector3::new(obs.normalized.x, obs.normalized.y, 1.0);
            let c = ray.dot(&p) / (ray.norm() * p.norm());
            Some(c.clamp(-1.0, 1.0).acos())
        }
        TriangulationResidual::Pixel { .. } => obs.camera.img_from_cam(&p).map(|q| (q - obs.xy).norm()),
    }
}

fn is_inlier(obs: &TriangulationInput<'_>, x: &Vector3<f64>, kind: TriangulationResidual) -> bool {
    let max = match kind {
        TriangulationResidual::Angular { max_rad } => max_rad,
        TriangulationResidual::Pixel { max_px } => max_px,
    };
    residual(obs, x, kind).is_some_and(|r| r <= max)
}

fn max_pairwise_angle(centers: &[Vector3<f64>], x: &Vector3<f64>) -> f64 {
    let mut best = 0.0f64;
    for i in 0..centers.len() {
        for j in i + 1..centers.len() {
            best = best.max(triangulation_angle(&centers[i], &centers[j], x));
        }
    }
    best
}

/// Robust multi-view triangulation (COLMAP's `EstimateTriangulation`): LO-RANSAC over
/// observation pairs. A hypothesis is the two-view DLT of a pair whose triangulation angle is
/// `≥ min_angle_rad` and whose point has positive depth in both views; its support is the number
/// of observations with residual within the threshold (ties: the smaller residual sum). Pairs
/// are enumerated exhaustively when there are at most `max_trials` of them, else sampled with
/// `rng`; the loop stops once `N = ⌈log(1 − confidence) / log(1 − w²)⌉` trials have run for the
/// best inlier ratio `w`. The best inlier set is re-triangulated with all its views
/// ([`triangulate_multi_view`]) and re-scored until it stops growing (local optimization).
/// Returns the point and the inlier mask; `None` if fewer than two views agree, the point's
/// largest pairwise triangulation angle is below `min_angle_rad`, or (pixel residual) the
/// final [`check_point`] fails.
pub fn triangulate_robust(
    observations: &[TriangulationInput<'_>],
    kind: TriangulationResidual,
    min_angle_rad: f64,
    max_trials: usize,
    confidence: f64,
    rng: &mut ChaCha8Rng,
) -> Option<(Vector3<f64>, Vec<bool>)> {
    let n = observations.len();
    if n < 2 {
        return None;
    }
    let score = |x: &Vector3<f64>| -> (usize, f64, Vec<bool>) {
        let mut count = 0;
        let mut sum = 0.0;
        let mask: Vec<bool> = observations
            .iter()
            .map(|o| {
                let ok = is_inlier(o, x, kind);
                if ok {
                    count += 1;
                    sum += residual(o, x, kind).unwrap_or(0.0);
                }
                ok
            })
            .collect();
        (count, sum, mask)
    };
    let num_pairs = n * (n - 1) / 2;
    let exhaustive = num_pairs <= max_trials.max(1);
    let total_trials = if exhaustive { num_pairs } else { max_trials.max(1) };
    let mut best: Option<(usize, f64, Vector3<f64>, Vec<bool>)> = None;
    let (mut pi, mut pj) = (0usize, 1usize);
    let mut trial = 0usize;
    while trial < total_trials {
        let (i, j) = if exhaustive {
            let ij = (pi, pj);
            pj += 1;
            if pj == n {
                pi += 1;
                pj = pi + 1;
            }
            ij
        } else {
            let i = rng.random_range(0..n);
            let mut j = rng.random_range(0..n - 1);
            if j >= i {
                j += 1;
            }
            (i, j)
        };
        trial += 1;
        let (a, b) = (&observations[i], &observations[j]);
        let Some(x) = triangulate_two_view(
            &a.cam_from_world.matrix3x4(),
            &b.cam_from_world.matrix3x4(),
            &a.normalized,
            &b.normalized,
        ) else {
            continue;
        };
        if triangulation_angle(&a.center, &b.center, &x) < min_angle_rad
            || !is_inlier(a, &x, kind)
            || !is_inlier(b, &x, kind)
        {
            continue;
        }
        let (count, sum, mask) = score(&x);
        let better = match &best {
            None => true,
            Some((c, s, _, _)) => count > *c || (count == *c && sum < *s),
        };
        if better {
            best = Some((count, sum, x, mask));
            let w = count as f64 / n as f64;
            if w >= 1.0 {
                break;
            }
            let needed = ((1.0 - confidence).ln() / (1.0 - w * w).ln()).ceil();
            if needed.is_finite() && (trial as f64) >= needed {
                break;
            }
        } else if let Some((c, _, _, _)) = &best {
            let w = *c as f64 / n as f64;
            let needed = ((1.0 - confidence).ln() / (1.0 - w * w).ln()).ceil();
            if needed.is_finite() && (trial as f64) >= needed {
                break;
            }
        }
    }
    let (mut count, _, mut x, mut mask) = best?;
    // Local optimization: re-triangulate from all inliers until the set stops growing.
    for _ in 0..3 {
        let (poses, pts): (Vec<_>, Vec<_>) = observations
            .iter()
            .zip(&mask)
            .filter(|(_, m)| **m)
            .map(|(o, _)| (o.cam_from_world.matrix3x4(), o.normalized))
            .unzip();
        let Some(refined) = triangulate_multi_view(&poses, &pts) else { break };
        let (c, _, m) = score(&refined);
        if c < count || c < 2 {
            break;
        }
        let grew = c > count;
        (count, x, mask) = (c, refined, m);
        if !grew {
            break;
        }
    }
    if count < 2 {
        return None;
    }
    let inliers: Vec<&TriangulationInput<'_>> =
        observations.iter().zip(&mask).filter(|(_, m)| **m).map(|(o, _)| o).collect();
    let centers: Vec<Vector3<f64>> = inliers.iter().map(|o| o.center).collect();
    if max_pairwise_angle(&centers, &x) < min_angle_rad {
        return None;
    }
    if let TriangulationResidual::Pixel { max_px } = kind {
        let views: Vec<Observation<'_>> = inliers
            .iter()
            .map(|o| Observation { cam_from_world: o.cam_from_world, camera: o.camera, xy: o.xy })
            .collect();
        let checks = TriangulationChecks { max_reproj_error_px: max_px, min_tri_angle_deg: min_angle_rad.to_degrees() };
        check_point(&x, &views, &checks).ok()?;
    }
    Some((x, mask))
}

/// A registered image as the refinement sees it (refreshed after every bundle adjustment).
#[derive(Debug, Clone)]
struct View {
    image_id: ImageId,
    camera_id: CameraId,
    cam_from_world: Rigid3,
    center: Vector3<f64>,
}

/// The working state: views, tracks and the track ↔ point bookkeeping.
struct State {
    tracks: TrackSet,
    /// For each track element: the view index (`usize::MAX` if its image is not active).
    element_view: Vec<usize>,
    views: Vec<View>,
    view_of_image: BTreeMap<ImageId, usize>,
    /// Whether a view is still registered.
    active: Vec<bool>,
    point_of_track: Vec<Option<Point3DId>>,
    tracks_of_point: BTreeMap<Point3DId, Vec<u32>>,
    next_point_id: Point3DId,
}

/// Counts of one triangulation / completion / merge pass.
#[derive(Debug, Default)]
struct GrowCounts {
    created_points: usize,
    created_observations: usize,
    completed: usize,
    merged: usize,
}

/// Counts of one filter pass.
#[derive(Debug, Default, Clone, Copy)]
struct FilterCounts {
    observations: usize,
    small_angle_points: usize,
}

impl State {
    fn refresh_views(&mut self, rec: &Reconstruction) {
        for (k, v) in self.views.iter_mut().enumerate() {
            match rec.cam_from_world(v.image_id) {
                Some(p) if self.active[k] => {
                    v.cam_from_world = p;
                    v.center = p.center();
                }
                _ => self.active[k] = false,
            }
        }
    }

    fn input<'a>(&'a self, rec: &'a Reconstruction, e: &TrackElement, view: usize) -> Option<TriangulationInput<'a>> {
        let v = &self.views[view];
        let camera = rec.cameras.get(&v.camera_id)?;
        let xy = rec.images.get(&e.image_id)?.points2d.get(e.point2d_idx as usize)?.xy;
        let normalized = camera.cam_from_img(&xy).ok()?;
        Some(TriangulationInput { cam_from_world: &v.cam_from_world, center: v.center, camera, xy, normalized })
    }

    fn error_px(&self, rec: &Reconstruction, e: &TrackElement, view: usize, x: &Vector3<f64>) -> Option<f64> {
        let v = &self.views[view];
        let camera = rec.cameras.get(&v.camera_id)?;
        let xy = rec.images.get(&e.image_id)?.points2d.get(e.point2d_idx as usize)?.xy;
        camera.img_from_world(&v.cam_from_world, x).map(|q| (q - xy).norm())
    }

    fn link(rec: &mut Reconstruction, e: &TrackElement, pid: Option<Point3DId>) {
        if let Some(p2) = rec.images.get_mut(&e.image_id).and_then(|im| im.points2d.get_mut(e.point2d_idx as usize)) {
            p2.point3d_id = pid;
        }
    }

    fn delete_point(&mut self, rec: &mut Reconstruction, pid: Point3DId) {
        if let Some(p) = rec.points3d.remove(&pid) {
            for e in &p.track {
                Self::link(rec, e, None);
            }
        }
        for t in self.tracks_of_point.remove(&pid).unwrap_or_default() {
            self.point_of_track[t as usize] = None;
        }
    }

    /// Triangulates every track without a point (in parallel, applied in track order).
    fn triangulate_missing(
        &mut self,
        rec: &mut Reconstruction,
        kind: TriangulationResidual,
        options: &GlobalRefinementOptions,
    ) -> GrowCounts {
        let min_angle = options.min_triangulation_angle_deg.to_radians();
        let todo: Vec<usize> = (0..self.tracks.len()).filter(|&t| self.point_of_track[t].is_none()).collect();
        let results: Vec<Option<(Vector3<f64>, Vec<TrackElement>)>> = {
            let this = &*self;
            let rec_ref = &*rec;
            todo.par_iter()
                .map(|&t| {
                    let range = this.tracks.offsets[t]..this.tracks.offsets[t + 1];
                    let mut elems = Vec::with_capacity(range.len());
                    let mut inputs = Vec::with_capacity(range.len());
                    for k in range {
                        let view = this.element_view[k];
                        if view == usize::MAX || !this.active[view] {
                            continue;
                        }
                        let e = this.tracks.elements[k];
                        if let Some(i) = this.input(rec_ref, &e, view) {
                            elems.push(e);
                            inputs.push(i);
                        }
                    }
                    let mut rng =
                        ChaCha8Rng::seed_from_u64(options.seed ^ (t as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
                    let (x, mask) = triangulate_robust(
                        &inputs,
                        kind,
                        min_angle,
                        options.ransac_max_trials,
                        options.ransac_confidence,
                        &mut rng,
                    )?;
                    let track: Vec<TrackElement> =
                        elems.into_iter().zip(mask).filter(|(_, m)| *m).map(|(e, _)| e).collect();
                    Some((x, track))
                })
                .collect()
        };
        let mut counts = GrowCounts::default();
        for (&t, r) in todo.iter().zip(results) {
            let Some((xyz, track)) = r else { continue };
            let pid = self.next_point_id;
            self.next_point_id += 1;
            for e in &track {
                Self::link(rec, e, Some(pid));
            }
            counts.created_points += 1;
            counts.created_observations += track.len();
            rec.points3d.insert(pid, Point3D { xyz, color: [128, 128, 128], error: -1.0, track });
            self.point_of_track[t] = Some(pid);
            self.tracks_of_point.insert(pid, vec![t as u32]);
        }
        counts
    }

    /// Adds to every point the observations of its tracks it lacks whose reprojection error is
    /// within `max_px` (COLMAP's `IncrementalTriangulator::Complete`).
    fn complete(&mut self, rec: &mut Reconstruction, max_px: f64) -> usize {
        let points: Vec<(Point3DId, Vec<u32>)> = self.tracks_of_point.iter().map(|(&p, t)| (p, t.clone())).collect();
        let additions: Vec<Vec<TrackElement>> = {
            let this = &*self;
            let rec_ref = &*rec;
            points
                .par_iter()
                .map(|(pid, tracks)| {
                    let Some(p) = rec_ref.points3d.get(pid) else { return Vec::new() };
                    let mut add = Vec::new();
                    for &t in tracks {
                        let t = t as usize;
                        for k in this.tracks.offsets[t]..this.tracks.offsets[t + 1] {
                            let view = this.element_view[k];
                            if view == usize::MAX || !this.active[view] {
                                continue;
                            }
                            let e = this.tracks.elements[k];
                            let linked = rec_ref
                                .images
                                .get(&e.image_id)
                                .and_then(|im| im.points2d.get(e.point2d_idx as usize))
                                .is_none_or(|p2| p2.point3d_id.is_some());
                            if linked || p.track.iter().any(|o| o.image_id == e.image_id) {
                                continue;
                            }
                            if this.error_px(rec_ref, &e, view, &p.xyz).is_some_and(|err| err <= max_px) {
                                add.push(e);
                            }
                        }
                    }
                    add
                })
                .collect()
        };
        let mut n = 0;
        for ((pid, _), add) in points.iter().zip(additions) {
            if add.is_empty() {
                continue;
            }
            for e in &add {
                Self::link(rec, e, Some(*pid));
            }
            n += add.len();
            if let Some(p) = rec.points3d.get_mut(pid) {
                p.track.extend(add);
                p.track.sort_unstable();
            }
        }
        n
    }

    /// Merges the points of tracks that a refused (conflicting) match linked when the merged
    /// point reprojects within `max_px` in every view and has a triangulation angle of at least
    /// `min_angle_rad` (COLMAP's `IncrementalTriangulator::MergeAllTracks` /
    /// `merge_max_reproj_error`): every observation of both points, those of a shared image
    /// included, must reproject within `max_px`. In an image both points observe, the
    /// observation closer to the merged point is kept and the other one unlinked (one
    /// observation per image).
    fn merge(&mut self, rec: &mut Reconstruction, max_px: f64, min_angle_rad: f64) -> usize {
        let mut merged = 0;
        let links = self.tracks.split_links.clone();
        for (a, b) in links {
            let (Some(pa), Some(pb)) = (self.point_of_track[a as usize], self.point_of_track[b as usize]) else {
                continue;
            };
            if pa == pb {
                continue;
            }
            let (Some(p1), Some(p2)) = (rec.points3d.get(&pa), rec.points3d.get(&pb)) else { continue };
            let mut all = p1.track.clone();
            all.extend_from_slice(&p2.track);
            all.sort_unstable();
            let mut inputs = Vec::with_capacity(all.len());
            for e in &all {
                let Some(&view) = self.view_of_image.get(&e.image_id) else { break };
                let Some(i) = self.input(rec, e, view) else { break };
                inputs.push(i);
            }
            if inputs.len() != all.len() {
                continue;
            }
            // Triangulate from everything; every observation, both of a shared image included,
            // must reproject within `max_px` (a shared image then holds two keypoints of one
            // physical point within `2 max_px`, e.g. a feature detected twice a few pixels apart
            // — the reason the tracks were split). Then keep per image the closer observation.
            let poses: Vec<_> = inputs.iter().map(|o| o.cam_from_world.matrix3x4()).collect();
            let pts: Vec<_> = inputs.iter().map(|o| o.normalized).collect();
            let Some(x0) = triangulate_multi_view(&poses, &pts) else { continue };
            if !inputs.iter().all(|o| is_inlier(o, &x0, TriangulationResidual::Pixel { max_px })) {
                continue;
            }
            let err =
                |k: usize| residual(&inputs[k], &x0, TriangulationResidual::Pixel { max_px }).unwrap_or(f64::INFINITY);
            let mut keep: Vec<usize> = Vec::with_capacity(all.len());
            for k in 0..all.len() {
                match keep.last_mut() {
                    Some(prev) if all[*prev].image_id == all[k].image_id => {
                        if err(k) < err(*prev) {
                            *prev = k;
                        }
                    }
                    _ => keep.push(k),
                }
            }
            let track: Vec<TrackElement> = keep.iter().map(|&k| all[k]).collect();
            let kept_inputs: Vec<&TriangulationInput<'_>> = keep.iter().map(|&k| &inputs[k]).collect();
            let poses: Vec<_> = kept_inputs.iter().map(|o| o.cam_from_world.matrix3x4()).collect();
            let pts: Vec<_> = kept_inputs.iter().map(|o| o.normalized).collect();
            let Some(x) = triangulate_multi_view(&poses, &pts) else { continue };
            let views: Vec<Observation<'_>> = kept_inputs
                .iter()
                .map(|o| Observation { cam_from_world: o.cam_from_world, camera: o.camera, xy: o.xy })
                .collect();
            let checks =
                TriangulationChecks { max_reproj_error_px: max_px, min_tri_angle_deg: min_angle_rad.to_degrees() };
            if check_point(&x, &views, &checks).is_err() {
                continue;
            }
            let dropped: Vec<TrackElement> = all.iter().filter(|e| !track.contains(e)).copied().collect();
            // Merge pb into pa.
            rec.points3d.remove(&pb);
            for e in &dropped {
                Self::link(rec, e, None);
            }
            for e in &track {
                Self::link(rec, e, Some(pa));
            }
            if let Some(p) = rec.points3d.get_mut(&pa) {
                p.xyz = x;
                p.track = track;
            }
            let moved = self.tracks_of_point.remove(&pb).unwrap_or_default();
            for &t in &moved {
                self.point_of_track[t as usize] = Some(pa);
            }
            self.tracks_of_point.entry(pa).or_default().extend(moved);
            merged += 1;
        }
        merged
    }

    /// Removes observations with error `> max_px` (or negative depth), deletes points left with
    /// fewer than two, and deletes points whose largest pairwise triangulation angle is below
    /// `min_angle_rad` (COLMAP's `ObservationManager::FilterPoints3DWithLargeReprojectionError`
    /// and `FilterPoints3DWithSmallTriangulationAngle`).
    fn filter(&mut self, rec: &mut Reconstruction, max_px: f64, min_angle_rad: f64) -> FilterCounts {
        enum Decision {
            Keep,
            Remove(Vec<TrackElement>),
            Delete { small_angle: bool },
        }
        let ids: Vec<Point3DId> = rec.points3d.keys().copied().collect();
        let decisions: Vec<Decision> = {
            let this = &*self;
            let rec_ref = &*rec;
            ids.par_iter()
                .map(|pid| {
                    let p = &rec_ref.points3d[pid];
                    let mut bad = Vec::new();
                    let mut centers = Vec::with_capacity(p.track.len());
                    for e in &p.track {
                        let ok = this.view_of_image.get(&e.image_id).is_some_and(|&v| {
                            this.active[v] && this.error_px(rec_ref, e, v, &p.xyz).is_some_and(|err| err <= max_px)
                        });
                        if ok {
                            centers.push(this.views[this.view_of_image[&e.image_id]].center);
                        } else {
                            bad.push(*e);
                        }
                    }
                    if centers.len() < 2 {
                        return Decision::Delete { small_angle: false };
                    }
                    if max_pairwise_angle(&centers, &p.xyz) < min_angle_rad {
                        return Decision::Delete { small_angle: true };
                    }
                    if bad.is_empty() {
                        Decision::Keep
                    } else {
                        Decision::Remove(bad)
                    }
                })
                .collect()
        };
        let mut counts = FilterCounts::default();
        for (pid, d) in ids.iter().zip(decisions) {
            match d {
                Decision::Keep => {}
                Decision::Remove(bad) => {
                    for e in &bad {
                        Self::link(rec, e, None);
                    }
                    counts.observations += bad.len();
                    if let Some(p) = rec.points3d.get_mut(pid) {
                        p.track.retain(|e| !bad.contains(e));
                    }
                }
                Decision::Delete { small_angle } => {
                    counts.observations += rec.points3d.get(pid).map_or(0, |p| p.track.len());
                    counts.small_angle_points += small_angle as usize;
                    self.delete_point(rec, *pid);
                }
            }
        }
        counts
    }

    /// De-registers frames all of whose images have fewer than `min_obs` observations, until
    /// stable; returns the images de-registered now.
    fn deregister_weak(
        &mut self,
        rec: &mut Reconstruction,
        virtual_tracks: &[VirtualTrack],
        min_obs: usize,
    ) -> Vec<DeregisteredImage> {
        let mut out = Vec::new();
        loop {
            let mut count: BTreeMap<ImageId, usize> = BTreeMap::new();
            for o in virtual_tracks.iter().flat_map(|t| &t.observations) {
                *count.entry(o.image_id).or_insert(0) += 1;
            }
            for p in rec.points3d.values() {
                for e in &p.track {
                    *count.entry(e.image_id).or_insert(0) += 1;
                }
            }
            // Frames: weak if every active image in them is weak.
            let mut frame_weak: BTreeMap<u32, bool> = BTreeMap::new();
            for (k, v) in self.views.iter().enumerate() {
                if !self.active[k] {
                    continue;
                }
                let Some(frame_id) = rec.images.get(&v.image_id).map(|im| im.frame_id) else { continue };
                let weak = count.get(&v.image_id).copied().unwrap_or(0) < min_obs;
                let entry = frame_weak.entry(frame_id).or_insert(true);
                *entry = *entry && weak;
            }
            let weak_frames: BTreeSet<u32> = frame_weak.into_iter().filter(|(_, w)| *w).map(|(f, _)| f).collect();
            if weak_frames.is_empty() {
                break;
            }
            let mut removed_images = BTreeSet::new();
            for (k, v) in self.views.iter().enumerate() {
                if !self.active[k] {
                    continue;
                }
                let Some(im) = rec.images.get(&v.image_id) else { continue };
                if weak_frames.contains(&im.frame_id) {
                    self.active[k] = false;
                    removed_images.insert(v.image_id);
                    out.push(DeregisteredImage {
                        image_id: v.image_id,
                        name: im.name.clone(),
                        reason: DeregistrationReason::TooFewObservations {
                            num_observations: count.get(&v.image_id).copied().unwrap_or(0),
                            min_required: min_obs,
                        },
                    });
                }
            }
            for f in &weak_frames {
                if let Some(frame) = rec.frames.get_mut(f) {
                    frame.rig_from_world = None;
                }
            }
            // Remove their observations; delete points left with fewer than two.
            let ids: Vec<Point3DId> = rec.points3d.keys().copied().collect();
            for pid in ids {
                let Some(p) = rec.points3d.get_mut(&pid) else { continue };
                let gone: Vec<TrackElement> =
                    p.track.iter().filter(|e| removed_images.contains(&e.image_id)).copied().collect();
                if gone.is_empty() {
                    continue;
                }
                p.track.retain(|e| !removed_images.contains(&e.image_id));
                let remaining = p.track.len();
                for e in &gone {
                    Self::link(rec, e, None);
                }
                if remaining < 2 {
                    self.delete_point(rec, pid);
                }
            }
        }
        out
    }
}

/// Per-observation reprojection errors: sets each point's `error` to its mean and returns the
/// mean over all observations (0 for none).
fn update_point_errors(rec: &mut Reconstruction) -> f64 {
    let mut total = 0.0;
    let mut n = 0usize;
    let poses: BTreeMap<ImageId, Rigid3> =
        rec.registered_image_ids().into_iter().filter_map(|id| rec.cam_from_world(id).map(|p| (id, p))).collect();
    let errors: Vec<(Point3DId, f64, usize)> = rec
        .points3d
        .iter()
        .map(|(&pid, p)| {
            let mut sum = 0.0;
            let mut k = 0usize;
            for e in &p.track {
                let err = (|| {
                    let im = rec.images.get(&e.image_id)?;
                    let cam = rec.cameras.get(&im.camera_id)?;
                    let xy = im.points2d.get(e.point2d_idx as usize)?.xy;
                    let q = cam.img_from_world(poses.get(&e.image_id)?, &p.xyz)?;
                    Some((q - xy).norm())
                })();
                if let Some(err) = err {
                    sum += err;
                    k += 1;
                }
            }
            (pid, sum, k)
        })
        .collect();
    for (pid, sum, k) in errors {
        total += sum;
        n += k;
        if let Some(p) = rec.points3d.get_mut(&pid) {
            p.error = if k > 0 { sum / k as f64 } else { -1.0 };
        }
    }
    if n > 0 {
        total / n as f64
    } else {
        0.0
    }
}

fn validate(options: &GlobalRefinementOptions) -> Result<(), RefinementError> {
    let positive = |v: f64, name: &str| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(RefinementError::InvalidOptions(format!("{name} must be a positive finite number, got {v}")))
        }
    };
    positive(options.max_reprojection_error_px, "max_reprojection_error_px")?;
    positive(options.create_max_angle_error_deg, "create_max_angle_error_deg")?;
    positive(options.merge_max_reprojection_error_px, "merge_max_reprojection_error_px")?;
    if !(options.min_triangulation_angle_deg.is_finite() && (0.0..90.0).contains(&options.min_triangulation_angle_deg))
    {
        return Err(RefinementError::InvalidOptions(format!(
            "min_triangulation_angle_deg must be in [0, 90), got {}",
            options.min_triangulation_angle_deg
        )));
    }
    if !(options.filter_scale_start >= 1.0 && options.filter_scale_start.is_finite()) {
        return Err(RefinementError::InvalidOptions(format!(
            "filter_scale_start must be ≥ 1, got {}",
            options.filter_scale_start
        )));
    }
    if !(options.ransac_confidence > 0.0 && options.ransac_confidence < 1.0) {
        return Err(RefinementError::InvalidOptions(format!(
            "ransac_confidence must be in (0, 1), got {}",
            options.ransac_confidence
        )));
    }
    if options.num_rounds == 0 || options.ba_max_iterations == 0 {
        return Err(RefinementError::InvalidOptions("num_rounds and ba_max_iterations must be ≥ 1".into()));
    }
    BuiltinLoss::new(options.loss.kind, options.loss.scale).map_err(RefinementError::InvalidOptions)?;
    Ok(())
}

/// Triangulates, bundle-adjusts, filters, re-triangulates and merges `rec` into a finished
/// sparse model (see the module docs). On error `rec` may be partially refined.
pub fn refine_reconstruction(
    rec: &mut Reconstruction,
    graph: &CorrespondenceGraph,
    options: &GlobalRefinementOptions,
) -> Result<RefinementSummary, RefinementError> {
    refine_reconstruction_with_virtual(rec, graph, &mut Vec::new(), options)
}

/// [`refine_reconstruction`] with virtual tracks (GLUEMAP's augmented bundle adjustment, paper
/// §3.4, reference-notes.md §17): every bundle adjustment also has `virtual_tracks` (their
/// points free, loss `virtual_loss`), every filter also removes virtual observations whose
/// reprojection error (through the signed depth) exceeds the round's threshold or whose image
/// is no longer registered, and drops virtual tracks left with fewer than 2 observations;
/// virtual observations count towards `min_num_observations_per_image`. The virtual tracks are
/// updated in place.
pub fn refine_reconstruction_with_virtual(
    rec: &mut Reconstruction,
    graph: &CorrespondenceGraph,
    virtual_tracks: &mut Vec<VirtualTrack>,
    options: &GlobalRefinementOptions,
) -> Result<RefinementSummary, RefinementError> {
    validate(options)?;
    match options.num_threads {
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build()
            .map_err(|e| RefinementError::ThreadPool(e.to_string()))?
            .install(|| run(rec, graph, virtual_tracks, options)),
        None => run(rec, graph, virtual_tracks, options),
    }
}

/// Removes the virtual observations of unregistered images and those reprojecting farther than
/// `max_px` (signed-depth projection, as the bundle adjustment sees them); drops tracks left
/// with fewer than 2. Returns the observations removed.
fn filter_virtual_tracks(rec: &Reconstruction, tracks: &mut Vec<VirtualTrack>, max_px: f64) -> usize {
    let poses: BTreeMap<ImageId, (Rigid3, &Camera)> = rec
        .registered_image_ids()
        .into_iter()
        .filter_map(|id| {
            let camera = rec.cameras.get(&rec.images.get(&id)?.camera_id)?;
            Some((id, (rec.cam_from_world(id)?, camera)))
        })
        .collect();
    let before = num_virtual_observations(tracks);
    tracks.par_iter_mut().for_each(|t| {
        let x = t.xyz;
        t.observations.retain(|o| {
            poses.get(&o.image_id).is_some_and(|(pose, camera)| {
                camera.img_from_cam_unchecked(&pose.transform_point(&x)).is_some_and(|xy| (xy - o.xy).norm() <= max_px)
            })
        });
    });
    tracks.retain(|t| t.observations.len() >= 2);
    before - num_virtual_observations(tracks)
}

fn num_virtual_observations(tracks: &[VirtualTrack]) -> usize {
    tracks.iter().map(|t| t.observations.len()).sum()
}

fn run(
    rec: &mut Reconstruction,
    graph: &CorrespondenceGraph,
    virtual_tracks: &mut Vec<VirtualTrack>,
    options: &GlobalRefinementOptions,
) -> Result<RefinementSummary, RefinementError> {
    let t_start = Instant::now();
    // Points2D from the graph; no 3D points.
    rec.points3d.clear();
    let registered = rec.registered_image_ids();
    for &id in &registered {
        if !graph.images.contains_key(&id) {
            return Err(RefinementError::ImageNotInGraph(id));
        }
    }
    for (id, image) in rec.images.iter_mut() {
        match graph.images.get(id) {
            Some(g) => {
                image.points2d = g.keypoints.iter().map(|&xy| Point2D { xy, point3d_id: None }).collect();
            }
            None => image.points2d.iter_mut().for_each(|p| p.point3d_id = None),
        }
    }
    rec.check_consistency().map_err(|errs| {
        RefinementError::InvalidReconstruction(errs.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; "))
    })?;
    if registered.len() < 2 {
        return Err(RefinementError::TooFewImages);
    }

    let image_set: BTreeSet<ImageId> = registered.iter().copied().collect();
    let tracks = build_tracks(graph, &image_set, &options.tracks)?;
    let mut views = Vec::with_capacity(registered.len());
    let mut view_of_image = BTreeMap::new();
    for &id in &registered {
        let (Some(image), Some(pose)) = (rec.images.get(&id), rec.cam_from_world(id)) else { continue };
        view_of_image.insert(id, views.len());
        views.push(View { image_id: id, camera_id: image.camera_id, cam_from_world: pose, center: pose.center() });
    }
    let element_view: Vec<usize> =
        tracks.elements.iter().map(|e| view_of_image.get(&e.image_id).copied().unwrap_or(usize::MAX)).collect();
    let num_tracks = tracks.len();
    let mut state = State {
        point_of_track: vec![None; num_tracks],
        tracks,
        element_view,
        active: vec![true; views.len()],
        views,
        view_of_image,
        tracks_of_point: BTreeMap::new(),
        next_point_id: 1,
    };
    let mut summary = RefinementSummary { track_stats: state.tracks.stats.clone(), ..Default::default() };

    let min_angle = options.min_triangulation_angle_deg.to_radians();
    let ba_options = BundleAdjustmentOptions {
        refine_focal_length: options.refine_focal_length,
        refine_principal_point: options.refine_principal_point,
        refine_extra_params: options.refine_extra_params,
        loss: options.loss,
        constant_cameras: options.constant_cameras.clone(),
        camera_refinement: options.camera_refinement.clone(),
        gauge: Gauge::TwoCamsFromWorld,
        // Stock Ceres tolerances, as GLUEMAP's augmented BA (reference-notes.md §17.4): COLMAP's
        // mapper options (function tolerance 0, gradient 1e-4) run every solve to the
        // iteration cap, ~10× the time for no measurable gain in pose accuracy.
        solver: SolverOptions {
            max_num_iterations: options.ba_max_iterations,
            function_tolerance: 1e-6,
            gradient_tolerance: 1e-10,
            parameter_tolerance: 1e-8,
            ..SolverOptions::colmap_bundle_adjustment()
        },
        num_threads: options.num_threads,
        min_track_length: options.ba_min_track_length,
        virtual_loss: options.virtual_loss,
        virtual_weight: options.virtual_weight,
        virtual_min_angle_deg: options.virtual_min_angle_deg,
        ..BundleAdjustmentOptions::default()
    };
    let threshold =
        |round: usize| (options.filter_scale_start - round as f64).max(1.0) * options.max_reprojection_error_px;

    // Round 0 creation at the input poses, angular residual.
    let mut grow = state.triangulate_missing(
        rec,
        TriangulationResidual::Angular { max_rad: options.create_max_angle_error_deg.to_radians() },
        options,
    );
    if rec.points3d.is_empty() && virtual_tracks.is_empty() {
        return Err(RefinementError::NothingTriangulated { num_tracks });
    }
    let mut num_rounds_run = 0;
    for round in 0..options.num_rounds {
        let t_round = Instant::now();
        let tau = threshold(round);
        let ba = bundle_adjust_and_place_short_tracks(rec, virtual_tracks, &ba_options)?;
        state.refresh_views(rec);
        let filtered = state.filter(rec, tau, min_angle);
        let filtered_virtual = filter_virtual_tracks(rec, virtual_tracks, tau);
        // Re-triangulate, complete, merge with the better poses.
        let created = state.triangulate_missing(rec, TriangulationResidual::Pixel { max_px: tau }, options);
        let completed = state.complete(rec, tau);
        let merged = state.merge(rec, options.merge_max_reprojection_error_px.min(tau), min_angle);
        let mean_err = update_point_errors(rec);
        let num_obs = rec.num_observations();
        summary.rounds.push(RoundSummary {
            round,
            reprojection_threshold_px: tau,
            num_tracks,
            num_created_points: grow.created_points,
            num_completed_observations: grow.completed,
            num_merged_points: grow.merged,
            num_filtered_observations: filtered.observations,
            num_filtered_small_angle_points: filtered.small_angle_points,
            num_points: rec.points3d.len(),
            num_observations: num_obs,
            mean_track_length: rec.mean_track_length(),
            mean_reprojection_error_px: mean_err,
            ba_iterations: ba.iterations,
            ba_initial_rms_px: ba.initial_rms_px,
            ba_final_rms_px: ba.final_rms_px,
            ba_time_s: ba.time_s,
            num_virtual_observations: num_virtual_observations(virtual_tracks),
            num_filtered_virtual_observations: filtered_virtual,
            wall_time_s: t_round.elapsed().as_secs_f64(),
        });
        grow = GrowCounts {
            created_points: created.created_points,
            created_observations: created.created_observations,
            completed,
            merged: merged + created.merged,
        };
        num_rounds_run = round + 1;
        let changes = filtered.observations + created.created_observations + completed + merged;
        if round >= 1 && (changes as f64) < options.max_refinement_change * num_obs.max(1) as f64 {
            summary.converged = true;
            break;
        }
        if rec.points3d.is_empty() && virtual_tracks.is_empty() {
            return Err(RefinementError::NothingTriangulated { num_tracks });
        }
    }

    // Final stage.
    let t_final = Instant::now();
    let tau = options.max_reprojection_error_px;
    summary.deregistered_images.extend(state.deregister_weak(
        rec,
        virtual_tracks,
        options.min_num_observations_per_image,
    ));
    let created = state.triangulate_missing(rec, TriangulationResidual::Pixel { max_px: tau }, options);
    let completed = state.complete(rec, tau);
    let merged = state.merge(rec, options.merge_max_reprojection_error_px.min(tau), min_angle);
    if rec.points3d.is_empty() && virtual_tracks.is_empty() {
        return Err(RefinementError::NothingTriangulated { num_tracks });
    }
    // Final BA and filter, repeated while the filter removes something (an outlier pulls the
    // solution even under the robust loss, so the model is re-adjusted without it), at most
    // `MAX_FINAL_BA` solves.
    let mut ba = bundle_adjust_and_place_short_tracks(rec, virtual_tracks, &ba_options)?;
    let (mut ba_iterations, mut ba_time_s, ba_initial_rms_px) = (ba.iterations, ba.time_s, ba.initial_rms_px);
    state.refresh_views(rec);
    let mut filtered = state.filter(rec, tau, min_angle);
    let mut filtered_virtual = filter_virtual_tracks(rec, virtual_tracks, tau);
    let mut num_filtered_total = filtered;
    for _ in 1..MAX_FINAL_BA {
        summary.deregistered_images.extend(state.deregister_weak(
            rec,
            virtual_tracks,
            options.min_num_observations_per_image,
        ));
        if (filtered.observations == 0 && filtered_virtual == 0) || rec.points3d.is_empty() {
            break;
        }
        ba = bundle_adjust_and_place_short_tracks(rec, virtual_tracks, &ba_options)?;
        ba_iterations += ba.iterations;
        ba_time_s += ba.time_s;
        state.refresh_views(rec);
        filtered = state.filter(rec, tau, min_angle);
        filtered_virtual += filter_virtual_tracks(rec, virtual_tracks, tau);
        num_filtered_total.observations += filtered.observations;
        num_filtered_total.small_angle_points += filtered.small_angle_points;
    }
    summary.deregistered_images.extend(state.deregister_weak(
        rec,
        virtual_tracks,
        options.min_num_observations_per_image,
    ));
    let filtered = num_filtered_total;
    let mean_err = update_point_errors(rec);
    let num_obs = rec.num_observations();
    summary.rounds.push(RoundSummary {
        round: num_rounds_run,
        reprojection_threshold_px: tau,
        num_tracks,
        num_created_points: grow.created_points + created.created_points,
        num_completed_observations: grow.completed + completed,
        num_merged_points: grow.merged + merged,
        num_filtered_observations: filtered.observations,
        num_filtered_small_angle_points: filtered.small_angle_points,
        num_points: rec.points3d.len(),
        num_observations: num_obs,
        mean_track_length: rec.mean_track_length(),
        mean_reprojection_error_px: mean_err,
        ba_iterations,
        ba_initial_rms_px,
        ba_final_rms_px: ba.final_rms_px,
        ba_time_s,
        num_virtual_observations: num_virtual_observations(virtual_tracks),
        num_filtered_virtual_observations: filtered_virtual,
        wall_time_s: t_final.elapsed().as_secs_f64(),
    });
    rec.check_consistency().map_err(|errs| {
        RefinementError::InvalidReconstruction(errs.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; "))
    })?;
    summary.num_registered_images = rec.registered_image_ids().len();
    summary.num_points = rec.points3d.len();
    summary.num_observations = num_obs;
    summary.mean_track_length = rec.mean_track_length();
    summary.mean_reprojection_error_px = mean_err;
    summary.fraction_tracks_triangulated = if num_tracks > 0 {
        state.point_of_track.iter().filter(|p| p.is_some()).count() as f64 / num_tracks as f64
    } else {
        0.0
    };
    summary.num_virtual_tracks = virtual_tracks.len();
    summary.num_virtual_observations = num_virtual_observations(virtual_tracks);
    summary.total_time_s = t_start.elapsed().as_secs_f64();
    Ok(summary)
}

#[cfg(test)]
#[path = "global_refinement_tests.rs"]
mod tests;
