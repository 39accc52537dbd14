//! Bundle adjustment of a [`Reconstruction`] — COLMAP 4.x's `DefaultBundleAdjuster`
//! (`src/colmap/estimators/bundle_adjustment_ceres.cc`) on our LM/Schur engine.
//!
//! # The problem (what COLMAP builds, and what we build)
//!
//! * **Images**: every registered image (or [`BundleAdjustmentOptions::image_ids`]). Each
//!   observation `points2D[i]` with a 3D point becomes a [`ReprojectionCost`] residual
//!   (points with tracks shorter than `min_track_length > 0` are skipped). An image none of
//!   whose observations projects (all points at or behind the camera at the start) carries no
//!   information: it is **skipped and counted** ([`BaSummary::skipped_images`]).
//! * **Poses**: one `Pose` block per frame (`rig_from_world`, rotation normalized first, as
//!   COLMAP does), constant if `!refine_rig_from_world` or listed in `constant_frames`; with
//!   `constant_rig_from_world_rotation` only the translation moves. Non-reference sensors of a
//!   rig get a `sensor_from_rig` block (constant if `!refine_sensor_from_rig`, or when the
//!   rig's reference sensor has no image in the problem — COLMAP's rule).
//! * **Cameras** (intrinsics shared by all images of a camera): constant when nothing is
//!   refined or listed in `constant_cameras`; otherwise the focal length(s), principal point
//!   and extra parameters not refined are held constant (COLMAP's `SubsetManifold`).
//! * **Points**: free, eliminated by the Schur complement; constant if `!refine_points3d`,
//!   listed in `constant_points`, or observed by images outside the problem (COLMAP).
//! * **Gauge** ([`Gauge::TwoCamsFromWorld`], COLMAP's BA default, see [`Gauge`]).
//! * **Loss**: `loss` for real observations (COLMAP's `loss_function_type/scale`, default
//!   trivial), `virtual_loss` times `virtual_weight` for virtual ones.
//! * **Linear solver**: like COLMAP's auto selection by the number of images: ≤ 50 dense
//!   Schur, ≤ 1000 sparse Schur, beyond iterative Schur (PCG, Schur-Jacobi).
//!
//! # Virtual tracks (GLUEMAP's augmented BA)
//!
//! [`VirtualTrack`]s are extra 3D points (free or constant) with observations in registered
//! images, projected with the *unchecked* projection (behind the camera allowed, pixel may be
//! outside the image, see [`ObservationKind::Virtual`]). **Skip rule**, evaluated once on the
//! initial parameters: with `p` the point in the camera frame, an observation is skipped (and
//! counted in [`BaSummary::num_virtual_skipped_near_image_plane`]) when the angle between the
//! ray to the point and the image plane is below `virtual_min_angle_deg` (default 5°), i.e.
//! when `|p_z| < sin(virtual_min_angle_deg) · ‖p‖` — GLUEMAP's `valid ⇔ |z_n| ≥ sin 5°` on the
//! normalized direction. Observations of images outside the problem are skipped and counted
//! in [`BaSummary::num_virtual_skipped_unregistered`].
//!
//! # Summary numbers
//!
//! RMS errors are `√(Σ‖r‖² / N)` over the `N` observations of the problem (unrobustified
//! pixel residuals; an observation whose projection fails counts as 0, COLMAP's
//! convention), real and virtual separately. Costs are Ceres' `½ Σ ρ(‖r‖²)`.

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0)` also rejects NaN

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Instant;

use nalgebra::{UnitQuaternion, Vector2, Vector3};
use rayon::prelude::*;

use super::lm::{self, LinearSolverChoice, SolveError, SolverOptions, TerminationType};
use super::loss::{BuiltinLoss, LossKind, RobustLoss, ScaledLoss};
use super::manifold::Manifold;
use super::problem::{BlockId, CostFunction, Problem};
use super::reprojection::{ObservationKind, ReprojectionCost};
use super::schur::LinearSolverKind;
use crate::scene::{CameraId, ConsistencyError, FrameId, ImageId, Point3DId, Reconstruction, RigId, Rigid3, SensorId};

/// How the seven-degree-of-freedom gauge (similarity) is fixed (COLMAP's `BundleAdjustmentGauge`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gauge {
    /// Nothing is fixed beyond the constant blocks the options ask for.
    Unspecified,
    /// COLMAP's `FixGaugeWithTwoCamsFromWorld` (its BA controller's default): scanning images
    /// in ascending id, the first frame whose sensor pose is fixed (reference sensor or
    /// constant `sensor_from_rig`) is held constant, and in the next such frame with a
    /// baseline `t(rig1_from_world · rig2_from_world⁻¹)` larger than 1e-9 the translation
    /// coordinate of `rig2_from_world` with the largest baseline component is held constant.
    /// Frames already constant count. Falls back to [`Gauge::ThreePoints`] when no pair exists.
    TwoCamsFromWorld,
    /// COLMAP's `FixGaugeWithThreePoints`: hold constant three points whose coordinate
    /// vectors are linearly independent (already constant points count first), in ascending id.
    ThreePoints,
}

/// Which linear solver to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinearSolverSelection {
    /// COLMAP's rule on the number of images (see [`BundleAdjustmentOptions`]), except that a
    /// sparse choice whose Cholesky factor would be nearly full is solved dense
    /// ([`crate::optim::lm::SolverOptions::dense_fill_switch`]) and an iterative choice whose
    /// factor would be small is solved sparse
    /// ([`crate::optim::lm::SolverOptions::sparse_switch_max_factor_entries`]).
    Auto,
    Dense,
    Sparse,
    Iterative,
}

/// Options, named and defaulted as pycolmap 4.2.1's `BundleAdjustmentOptions()` (+ its
/// `BundleAdjustmentConfig` for the constant sets and the controller's gauge).
#[derive(Clone)]
pub struct BundleAdjustmentOptions {
    pub refine_focal_length: bool,
    pub refine_principal_point: bool,
    pub refine_extra_params: bool,
    pub refine_rig_from_world: bool,
    pub refine_sensor_from_rig: bool,
    pub constant_rig_from_world_rotation: bool,
    pub refine_points3d: bool,
    /// Skip points with shorter tracks (0 = keep all).
    pub min_track_length: usize,
    /// Loss of real observations (COLMAP: `ceres.loss_function_type/scale`, default trivial).
    pub loss: BuiltinLoss,
    /// Overrides `loss` with a custom (e.g. plugin) loss.
    pub custom_loss: Option<Arc<dyn RobustLoss>>,
    /// Images in the problem (None: all registered images).
    pub image_ids: Option<BTreeSet<ImageId>>,
    pub constant_frames: BTreeSet<FrameId>,
    pub constant_cameras: BTreeSet<CameraId>,
    /// Per-camera override of the three `refine_*` intrinsics flags.
    pub camera_refinement: BTreeMap<CameraId, IntrinsicsRefinement>,
    pub constant_points: BTreeSet<Point3DId>,
    pub gauge: Gauge,
    /// Ceres solver options (default: COLMAP's, see [`SolverOptions::colmap_bundle_adjustment`]).
    pub solver: SolverOptions,
    pub linear_solver: LinearSolverSelection,
    /// COLMAP's `max_num_images_direct_dense_cpu_solver` / `..._sparse_cpu_solver`.
    pub max_num_images_direct_dense_solver: usize,
    pub max_num_images_direct_sparse_solver: usize,
    /// Worker threads (None: rayon's global pool).
    pub num_threads: Option<usize>,
    /// Loss of virtual observations. Default: GLUEMAP's `pyceres.ArctanLoss(5.0)`, i.e.
    /// `ρ(s) = 5 atan(s / 5)`, which is our Arctan with scale `√5` px (our scale is in residual
    /// units, `ρ(s) = a² atan(s / a²)`, see [`super::loss`]).
    pub virtual_loss: BuiltinLoss,
    /// Weight `w` of every virtual residual block, `w ρ(s)` (Ceres' `ScaledLoss`; GLUEMAP: 1,
    /// the default here). A virtual observation carries its star's relative pose: its error is
    /// larger than a SIFT keypoint's and shared by the star's points, so weight 1 lets noisy
    /// stars pull views the real observations place well (the pipeline's `[bundle_adjustment]
    /// virtual_weight` is 0.01, measured in bench/hybrid).
    pub virtual_weight: f64,
    /// Virtual observations closer than this to the image plane are skipped (degrees).
    pub virtual_min_angle_deg: f64,
}

impl Default for BundleAdjustmentOptions {
    fn default() -> Self {
        Self {
            refine_focal_length: true,
            refine_principal_point: false,
            refine_extra_params: true,
            refine_rig_from_world: true,
            refine_sensor_from_rig: true,
            constant_rig_from_world_rotation: false,
            refine_points3d: true,
            min_track_length: 0,
            loss: BuiltinLoss { kind: LossKind::Trivial, scale: 1.0 },
            custom_loss: None,
            image_ids: None,
            constant_frames: BTreeSet::new(),
            constant_cameras: BTreeSet::new(),
            camera_refinement: BTreeMap::new(),
            constant_points: BTreeSet::new(),
            gauge: Gauge::TwoCamsFromWorld,
            solver: SolverOptions::colmap_bundle_adjustment(),
            linear_solver: LinearSolverSelection::Auto,
            max_num_images_direct_dense_solver: 50,
            max_num_images_direct_sparse_solver: 1000,
            num_threads: None,
            virtual_loss: BuiltinLoss { kind: LossKind::Arctan, scale: 5.0f64.sqrt() },
            virtual_weight: 1.0,
            virtual_min_angle_deg: 5.0,
        }
    }
}

impl std::fmt::Debug for BundleAdjustmentOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BundleAdjustmentOptions")
            .field("refine_focal_length", &self.refine_focal_length)
            .field("refine_principal_point", &self.refine_principal_point)
            .field("refine_extra_params", &self.refine_extra_params)
            .field("refine_rig_from_world", &self.refine_rig_from_world)
            .field("refine_sensor_from_rig", &self.refine_sensor_from_rig)
            .field("refine_points3d", &self.refine_points3d)
            .field("loss", &self.loss)
            .field("custom_loss", &self.custom_loss.as_ref().map(|l| l.describe()))
            .field("gauge", &self.gauge)
            .field("solver", &self.solver)
            .field("linear_solver", &self.linear_solver)
            .field("num_threads", &self.num_threads)
            .finish_non_exhaustive()
    }
}

/// Which intrinsics of one camera are refined (overrides the global `refine_*` flags).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IntrinsicsRefinement {
    pub focal_length: bool,
    pub principal_point: bool,
    pub extra_params: bool,
}

/// An observation of a virtual track.
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualObservation {
    pub image_id: ImageId,
    pub xy: Vector2<f64>,
}

/// A virtual 3D point and its observations (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualTrack {
    pub xyz: Vector3<f64>,
    pub constant: bool,
    pub observations: Vec<VirtualObservation>,
}

impl VirtualTrack {
    /// A free (optimised) track.
    pub fn new(xyz: Vector3<f64>, observations: Vec<VirtualObservation>) -> Self {
        Self { xyz, constant: false, observations }
    }
}

/// What a bundle adjustment did.
#[derive(Debug, Clone, PartialEq)]
pub struct BaSummary {
    pub termination: TerminationType,
    pub message: String,
    pub iterations: usize,
    pub successful_steps: usize,
    pub time_s: f64,
    pub initial_rms_px: f64,
    pub final_rms_px: f64,
    pub initial_virtual_rms_px: Option<f64>,
    pub final_virtual_rms_px: Option<f64>,
    pub initial_cost: f64,
    pub final_cost: f64,
    pub num_images: usize,
    pub num_points: usize,
    pub num_observations: usize,
    pub num_virtual_observations: usize,
    pub num_residuals: usize,
    pub num_free_parameters: usize,
    pub linear_solver: Option<LinearSolverKind>,
    /// Images left out because none of their observations projected at the start.
    pub skipped_images: Vec<ImageId>,
    /// Their observations.
    pub num_skipped_observations: usize,
    /// Standard observations whose projection failed (residual 0), before and after.
    pub num_failed_projections_initial: usize,
    pub num_failed_projections_final: usize,
    pub num_virtual_skipped_near_image_plane: usize,
    pub num_virtual_skipped_unregistered: usize,
    /// How the gauge was fixed, in words.
    pub gauge: String,
    /// Solver time split: evaluation, `JᵀJ` blocks, linear solves (see [`lm::SolverSummary`]).
    pub time_evaluate_s: f64,
    pub time_linearize_s: f64,
    pub time_linear_solve_s: f64,
    pub time_solver_s: f64,
    /// Linear-solver iterations (PCG or mixed-precision refinement steps) and mixed-precision
    /// fallbacks to f64 (see [`lm::SolverSummary`]).
    pub linear_solver_iterations: usize,
    pub mixed_precision_fallbacks: usize,
}

impl BaSummary {
    /// One line: `termination=… iterations=… initial_rms_px=… final_rms_px=… time_s=…`.
    pub fn line(&self) -> String {
        format!(
            "termination={} iterations={} images={} points={} observations={} initial_rms_px={:.6} final_rms_px={:.6} time_s={:.3} solver={}",
            self.termination.name(),
            self.iterations,
            self.num_images,
            self.num_points,
            self.num_observations,
            self.initial_rms_px,
            self.final_rms_px,
            self.time_s,
            self.linear_solver.map_or("none", |k| k.name())
        )
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BaError {
    #[error("bundle adjustment: the reconstruction is inconsistent: {}", .0.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; "))]
    InvalidReconstruction(Vec<ConsistencyError>),
    #[error("bundle adjustment: invalid options: {0}")]
    InvalidOptions(String),
    #[error("bundle adjustment: image {image_id} (camera {camera_id}) is a non-reference sensor of rig {rig_id} whose sensor_from_rig pose is unknown")]
    UnknownSensorFromRig { image_id: ImageId, camera_id: CameraId, rig_id: RigId },
    #[error("bundle adjustment: no observations to adjust (no registered image observes a 3D point)")]
    NoObservations,
    #[error("bundle adjustment: nothing to optimize: every camera, pose and point is constant")]
    NothingToOptimize,
    #[error("bundle adjustment: virtual track {track} has a non-finite coordinate or observation")]
    NonFiniteVirtualTrack { track: usize },
    #[error("bundle adjustment: virtual track {track} observes image {image_id}, which is not in the reconstruction")]
    VirtualTrackUnknownImage { track: usize, image_id: ImageId },
    #[error("bundle adjustment: failed to create a thread pool: {0}")]
    ThreadPool(String),
    #[error("bundle adjustment: {0}")]
    Solve(#[from] SolveError),
}

/// Bundle-adjusts `rec` in place (poses via frames, rigs' sensor poses, cameras, points).
pub fn bundle_adjust(rec: &mut Reconstruction, options: &BundleAdjustmentOptions) -> Result<BaSummary, BaError> {
    bundle_adjust_with_virtual(rec, &mut [], options)
}

/// [`bundle_adjust`] with additional virtual tracks (updated in place).
pub fn bundle_adjust_with_virtual(
    rec: &mut Reconstruction,
    virtual_tracks: &mut [VirtualTrack],
    options: &BundleAdjustmentOptions,
) -> Result<BaSummary, BaError> {
    match options.num_threads {
        // Already on a pool of that size (a star's worker pool): no second pool.
        Some(n) if rayon::current_num_threads() == n.max(1) => run(rec, virtual_tracks, options),
        Some(n) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n.max(1))
                .build()
                .map_err(|e| BaError::ThreadPool(e.to_string()))?;
            pool.install(|| run(rec, virtual_tracks, options))
        }
        None => run(rec, virtual_tracks, options),
    }
}

/// One observation in the problem.
struct Obs {
    cost: Arc<ReprojectionCost>,
    blocks: Vec<BlockId>,
    virtual_: bool,
}

fn normalized(p: &Rigid3) -> Rigid3 {
    Rigid3::new(UnitQuaternion::new_normalize(*p.rotation.quaternion()), p.translation)
}

fn pose_values(p: &Rigid3) -> [f64; 7] {
    let q = p.quat_wxyz();
    [q[0], q[1], q[2], q[3], p.translation.x, p.translation.y, p.translation.z]
}

fn pose_from_values(v: &[f64]) -> Rigid3 {
    Rigid3::from_colmap([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]])
}

fn validate_loss(l: &BuiltinLoss, what: &str) -> Result<(), BaError> {
    BuiltinLoss::new(l.kind, l.scale).map(|_| ()).map_err(|e| BaError::InvalidOptions(format!("{what}: {e}")))
}

fn run(
    rec: &mut Reconstruction,
    virtual_tracks: &mut [VirtualTrack],
    options: &BundleAdjustmentOptions,
) -> Result<BaSummary, BaError> {
    let t0 = Instant::now();
    rec.check_consistency().map_err(BaError::InvalidReconstruction)?;
    validate_loss(&options.loss, "loss")?;
    validate_loss(&options.virtual_loss, "virtual_loss")?;
    if !(options.virtual_weight.is_finite() && options.virtual_weight > 0.0) {
        return Err(BaError::InvalidOptions(format!(
            "virtual_weight must be a positive finite number, got {}",
            options.virtual_weight
        )));
    }
    if !(options.virtual_min_angle_deg.is_finite() && (0.0..90.0).contains(&options.virtual_min_angle_deg)) {
        return Err(BaError::InvalidOptions(format!(
            "virtual_min_angle_deg must be in [0, 90), got {}",
            options.virtual_min_angle_deg
        )));
    }
    for (track, t) in virtual_tracks.iter().enumerate() {
        if !t.xyz.iter().all(|v| v.is_finite()) || t.observations.iter().any(|o| !o.xy.iter().all(|v| v.is_finite())) {
            return Err(BaError::NonFiniteVirtualTrack { track });
        }
        if let Some(o) = t.observations.iter().find(|o| !rec.images.contains_key(&o.image_id)) {
            return Err(BaError::VirtualTrackUnknownImage { track, image_id: o.image_id });
        }
    }

    let image_ids: Vec<ImageId> = rec
        .registered_image_ids()
        .into_iter()
        .filter(|id| options.image_ids.as_ref().is_none_or(|s| s.contains(id)))
        .collect();

    // Per image: pose info; first pass finds images without any projectable observation.
    struct ImageInfo {
        frame_id: FrameId,
        rig_id: RigId,
        camera_id: CameraId,
        is_ref: bool,
        sensor_from_rig: Rigid3,
        rig_from_world: Rigid3,
    }
    let mut infos: BTreeMap<ImageId, ImageInfo> = BTreeMap::new();
    let images_with_virtual: BTreeSet<ImageId> =
        virtual_tracks.iter().flat_map(|t| t.observations.iter().map(|o| o.image_id)).collect();
    let mut skipped_images = Vec::new();
    let mut num_skipped_observations = 0;
    for &id in &image_ids {
        let image = &rec.images[&id];
        let frame = &rec.frames[&image.frame_id];
        let rig = &rec.rigs[&frame.rig_id];
        let sensor = SensorId::camera(image.camera_id);
        let is_ref = rig.ref_sensor_id == sensor;
        let sensor_from_rig = match rig.sensor_from_rig(sensor) {
            Some(p) => normalized(&p),
            None => {
                return Err(BaError::UnknownSensorFromRig {
                    image_id: id,
                    camera_id: image.camera_id,
                    rig_id: frame.rig_id,
                })
            }
        };
        let Some(rig_from_world) = frame.rig_from_world else { continue };
        let rig_from_world = normalized(&rig_from_world);
        let cam_from_world = sensor_from_rig * rig_from_world;
        let camera = &rec.cameras[&image.camera_id];
        let mut n_obs = 0;
        let mut n_ok = 0;
        for p2 in &image.points2d {
            let Some(pid) = p2.point3d_id else { continue };
            let p3 = &rec.points3d[&pid];
            if options.min_track_length > 0 && p3.track.len() < options.min_track_length {
                continue;
            }
            n_obs += 1;
            if camera.img_from_cam(&cam_from_world.transform_point(&p3.xyz)).is_some() {
                n_ok += 1;
            }
        }
        if n_obs > 0 && n_ok == 0 {
            skipped_images.push(id);
            num_skipped_observations += n_obs;
            continue;
        }
        if n_obs == 0 && !images_with_virtual.contains(&id) {
            continue;
        }
        infos.insert(
            id,
            ImageInfo {
                frame_id: image.frame_id,
                rig_id: frame.rig_id,
                camera_id: image.camera_id,
                is_ref,
                sensor_from_rig,
                rig_from_world,
            },
        );
    }

    let mut problem = Problem::new();
    let mut frame_block: BTreeMap<FrameId, BlockId> = BTreeMap::new();
    let mut sensor_block: BTreeMap<(RigId, CameraId), BlockId> = BTreeMap::new();
    let mut camera_block: BTreeMap<CameraId, BlockId> = BTreeMap::new();
    let mut point_block: BTreeMap<Point3DId, BlockId> = BTreeMap::new();
    let mut point_obs: BTreeMap<Point3DId, usize> = BTreeMap::new();
    let mut rig_has_ref: BTreeSet<RigId> = BTreeSet::new();
    let bad = |e: super::problem::ProblemError| BaError::Solve(SolveError::Problem(e));

    let refine_of = |cid: CameraId| {
        options.camera_refinement.get(&cid).copied().unwrap_or(IntrinsicsRefinement {
            focal_length: options.refine_focal_length,
            principal_point: options.refine_principal_point,
            extra_params: options.refine_extra_params,
        })
    };
    let camera_constant = |cid: CameraId| {
        let r = refine_of(cid);
        options.constant_cameras.contains(&cid) || !(r.focal_length || r.principal_point || r.extra_params)
    };
    for (&id, info) in &infos {
        if let std::collections::btree_map::Entry::Vacant(e) = frame_block.entry(info.frame_id) {
            let b = problem.add_parameter_block(&pose_values(&info.rig_from_world), Manifold::Pose).map_err(bad)?;
            if !options.refine_rig_from_world || options.constant_frames.contains(&info.frame_id) {
                problem.set_constant(b, true).map_err(bad)?;
            } else if options.constant_rig_from_world_rotation {
                problem.set_constant_coordinates(b, &[0, 1, 2]).map_err(bad)?;
            }
            e.insert(b);
        }
        if info.is_ref {
            rig_has_ref.insert(info.rig_id);
        } else if let std::collections::btree_map::Entry::Vacant(e) = sensor_block.entry((info.rig_id, info.camera_id))
        {
            let b = problem.add_parameter_block(&pose_values(&info.sensor_from_rig), Manifold::Pose).map_err(bad)?;
            if !options.refine_sensor_from_rig {
                problem.set_constant(b, true).map_err(bad)?;
            }
            e.insert(b);
        }
        if let std::collections::btree_map::Entry::Vacant(e) = camera_block.entry(info.camera_id) {
            let cam = &rec.cameras[&info.camera_id];
            let b = problem.add_parameter_block(&cam.params, Manifold::Euclidean(cam.params.len())).map_err(bad)?;
            if camera_constant(info.camera_id) {
                problem.set_constant(b, true).map_err(bad)?;
            } else {
                let mut fixed: Vec<usize> = Vec::new();
                let refine = refine_of(info.camera_id);
                if !refine.focal_length {
                    fixed.extend_from_slice(cam.model.focal_length_idxs());
                }
                if !refine.principal_point {
                    fixed.extend_from_slice(&cam.model.principal_point_idxs());
                }
                if !refine.extra_params {
                    fixed.extend(cam.model.extra_params_idxs());
                }
                problem.set_constant_coordinates(b, &fixed).map_err(bad)?;
            }
            e.insert(b);
        }
        let image = &rec.images[&id];
        for p2 in &image.points2d {
            let Some(pid) = p2.point3d_id else { continue };
            let p3 = &rec.points3d[&pid];
            if options.min_track_length > 0 && p3.track.len() < options.min_track_length {
                continue;
            }
            *point_obs.entry(pid).or_insert(0) += 1;
        }
    }
    // Sensor poses of rigs whose reference sensor is not in the problem stay constant.
    for (&(rig_id, _), &b) in &sensor_block {
        if !rig_has_ref.contains(&rig_id) {
            problem.set_constant(b, true).map_err(bad)?;
        }
    }
    for (&pid, &n) in &point_obs {
        let p3 = &rec.points3d[&pid];
        let b = problem.add_parameter_block(p3.xyz.as_slice(), Manifold::Euclidean(3)).map_err(bad)?;
        if !options.refine_points3d || options.constant_points.contains(&pid) || p3.track.len() > n {
            problem.set_constant(b, true).map_err(bad)?;
        } else {
            problem.set_eliminated(b, true).map_err(bad)?;
        }
        point_block.insert(pid, b);
    }
    if point_obs.is_empty() && virtual_tracks.iter().all(|t| t.observations.is_empty()) {
        return Err(BaError::NoObservations);
    }

    // Gauge.
    let gauge_images: Vec<ImageId> = infos.keys().copied().collect();
    let gauge =
        fix_gauge(options, rec, &gauge_images, &frame_block, &sensor_block, &point_block, &mut problem).map_err(bad)?;

    // Residuals.
    let real_loss: Option<Arc<dyn RobustLoss>> = match &options.custom_loss {
        Some(l) => Some(l.clone()),
        None if options.loss.kind == LossKind::Trivial => None,
        None => Some(Arc::new(options.loss)),
    };
    let real_loss = real_loss.map(|l| problem.add_loss(l));
    let virtual_loss = if options.virtual_weight != 1.0 {
        Some(problem.add_loss(Arc::new(ScaledLoss { loss: options.virtual_loss, weight: options.virtual_weight })))
    } else if options.virtual_loss.kind == LossKind::Trivial {
        None
    } else {
        Some(problem.add_loss(Arc::new(options.virtual_loss)))
    };
    let mut observations: Vec<Obs> = Vec::new();
    let mut num_failed_initial = 0;
    // Point-major order: the residuals of one point are adjacent in memory (the solver's
    // per-point passes stream through them).
    let cam_from_world: BTreeMap<ImageId, Rigid3> =
        infos.iter().map(|(&id, i)| (id, i.sensor_from_rig * i.rig_from_world)).collect();
    for (&pid, &pb) in &point_block {
        let p3 = &rec.points3d[&pid];
        for t in &p3.track {
            let Some(info) = infos.get(&t.image_id) else { continue };
            let image = &rec.images[&t.image_id];
            let camera = &rec.cameras[&info.camera_id];
            let p2 = &image.points2d[t.point2d_idx as usize];
            let mut blocks = vec![pb, frame_block[&info.frame_id]];
            if !info.is_ref {
                blocks.push(sensor_block[&(info.rig_id, info.camera_id)]);
            }
            blocks.push(camera_block[&info.camera_id]);
            if camera.img_from_cam(&cam_from_world[&t.image_id].transform_point(&p3.xyz)).is_none() {
                num_failed_initial += 1;
            }
            let cost = Arc::new(ReprojectionCost::new(
                camera.model,
                [p2.xy.x, p2.xy.y],
                ObservationKind::Standard,
                !info.is_ref,
            ));
            problem.add_residual_block(cost.clone() as Arc<dyn CostFunction>, real_loss, &blocks).map_err(bad)?;
            observations.push(Obs { cost, blocks, virtual_: false });
        }
    }
    let sin_min = options.virtual_min_angle_deg.to_radians().sin();
    let mut num_virtual_skipped_near = 0;
    let mut num_virtual_skipped_unreg = 0;
    let mut virtual_block = vec![None; virtual_tracks.len()];
    for (ti, t) in virtual_tracks.iter().enumerate() {
        for o in &t.observations {
            let Some(info) = infos.get(&o.image_id) else {
                num_virtual_skipped_unreg += 1;
                continue;
            };
            let cam_from_world = info.sensor_from_rig * info.rig_from_world;
            let p = cam_from_world.transform_point(&t.xyz);
            let norm = p.norm();
            if !(norm > 0.0) || p.z.abs() < sin_min * norm {
                num_virtual_skipped_near += 1;
                continue;
            }
            let pb = match virtual_block[ti] {
                Some(b) => b,
                None => {
                    let b = problem.add_parameter_block(t.xyz.as_slice(), Manifold::Euclidean(3)).map_err(bad)?;
                    if t.constant {
                        problem.set_constant(b, true).map_err(bad)?;
                    } else {
                        problem.set_eliminated(b, true).map_err(bad)?;
                    }
                    virtual_block[ti] = Some(b);
                    b
                }
            };
            let camera = &rec.cameras[&info.camera_id];
            let mut blocks = vec![pb, frame_block[&info.frame_id]];
            if !info.is_ref {
                blocks.push(sensor_block[&(info.rig_id, info.camera_id)]);
            }
            blocks.push(camera_block[&info.camera_id]);
            let cost =
                Arc::new(ReprojectionCost::new(camera.model, [o.xy.x, o.xy.y], ObservationKind::Virtual, !info.is_ref));
            problem.add_residual_block(cost.clone() as Arc<dyn CostFunction>, virtual_loss, &blocks).map_err(bad)?;
            observations.push(Obs { cost, blocks, virtual_: true });
        }
    }
    if observations.is_empty() {
        return Err(BaError::NoObservations);
    }
    if problem.blocks.iter().all(|b| b.free_size() == 0) {
        return Err(BaError::NothingToOptimize);
    }

    let (init_real, init_virtual, _) = rms(&problem, &observations);
    let mut solver_options = options.solver.clone();
    let n_images = infos.len();
    solver_options.linear_solver = match options.linear_solver {
        LinearSolverSelection::Dense => LinearSolverChoice::Fixed(LinearSolverKind::DenseSchur),
        LinearSolverSelection::Sparse => LinearSolverChoice::Fixed(LinearSolverKind::SparseSchur),
        LinearSolverSelection::Iterative => LinearSolverChoice::Fixed(LinearSolverKind::IterativeSchur),
        LinearSolverSelection::Auto => {
            LinearSolverChoice::Preferred(if n_images <= options.max_num_images_direct_dense_solver {
                LinearSolverKind::DenseSchur
            } else if n_images <= options.max_num_images_direct_sparse_solver {
                LinearSolverKind::SparseSchur
            } else {
                LinearSolverKind::IterativeSchur
            })
        }
    };
    let s = lm::solve(&mut problem, &solver_options)?;
    let (final_real, final_virtual, num_failed_final) = rms(&problem, &observations);

    // Write back.
    for (&fid, &b) in &frame_block {
        if let Some(f) = rec.frames.get_mut(&fid) {
            f.rig_from_world = Some(pose_from_values(problem.values(b)));
        }
    }
    for (&(rig_id, cam_id), &b) in &sensor_block {
        if let Some(rig) = rec.rigs.get_mut(&rig_id) {
            if let Some(entry) = rig.non_ref_sensors.iter_mut().find(|(s, _)| *s == SensorId::camera(cam_id)) {
                entry.1 = Some(pose_from_values(problem.values(b)));
            }
        }
    }
    for (&cid, &b) in &camera_block {
        if let Some(c) = rec.cameras.get_mut(&cid) {
            c.params.copy_from_slice(problem.values(b));
        }
    }
    for (&pid, &b) in &point_block {
        if let Some(p) = rec.points3d.get_mut(&pid) {
            let v = problem.values(b);
            p.xyz = Vector3::new(v[0], v[1], v[2]);
        }
    }
    for (t, b) in virtual_tracks.iter_mut().zip(&virtual_block) {
        if let Some(b) = b {
            let v = problem.values(*b);
            t.xyz = Vector3::new(v[0], v[1], v[2]);
        }
    }
    update_point_errors(rec, point_block.keys().copied());

    let num_virtual = observations.iter().filter(|o| o.virtual_).count();
    Ok(BaSummary {
        termination: s.termination,
        message: s.message,
        iterations: s.iterations,
        successful_steps: s.successful_steps,
        time_s: t0.elapsed().as_secs_f64(),
        initial_rms_px: init_real,
        final_rms_px: final_real,
        initial_virtual_rms_px: (num_virtual > 0).then_some(init_virtual),
        final_virtual_rms_px: (num_virtual > 0).then_some(final_virtual),
        initial_cost: s.initial_cost,
        final_cost: s.final_cost,
        num_images: n_images,
        num_points: point_block.len(),
        num_observations: observations.len() - num_virtual,
        num_virtual_observations: num_virtual,
        num_residuals: s.num_residuals,
        num_free_parameters: s.num_free_parameters,
        linear_solver: s.linear_solver,
        skipped_images,
        num_skipped_observations,
        num_failed_projections_initial: num_failed_initial,
        num_failed_projections_final: num_failed_final,
        num_virtual_skipped_near_image_plane: num_virtual_skipped_near,
        num_virtual_skipped_unregistered: num_virtual_skipped_unreg,
        gauge,
        time_evaluate_s: s.time_evaluate_s,
        time_linearize_s: s.time_linearize_s,
        time_linear_solve_s: s.time_linear_solve_s,
        time_solver_s: s.total_time_s,
        linear_solver_iterations: s.linear_solver_iterations,
        mixed_precision_fallbacks: s.mixed_precision_fallbacks,
    })
}

/// The per-image data the gauge needs.
struct GaugeImage {
    image_id: ImageId,
    frame_id: FrameId,
    rig_id: RigId,
    camera_id: CameraId,
    is_ref: bool,
}

fn fix_gauge(
    options: &BundleAdjustmentOptions,
    rec: &Reconstruction,
    image_ids: &[ImageId],
    frame_block: &BTreeMap<FrameId, BlockId>,
    sensor_block: &BTreeMap<(RigId, CameraId), BlockId>,
    point_block: &BTreeMap<Point3DId, BlockId>,
    problem: &mut Problem,
) -> Result<String, super::problem::ProblemError> {
    match options.gauge {
        Gauge::Unspecified => Ok("unspecified".into()),
        Gauge::ThreePoints => Ok(fix_three_points(point_block, problem)),
        Gauge::TwoCamsFromWorld => {
            if !options.refine_rig_from_world {
                return Ok("all frames constant".into());
            }
            let images: Vec<GaugeImage> = image_ids
                .iter()
                .map(|&id| {
                    let im = &rec.images[&id];
                    let fr = &rec.frames[&im.frame_id];
                    let is_ref = rec.rigs[&fr.rig_id].ref_sensor_id == SensorId::camera(im.camera_id);
                    GaugeImage {
                        image_id: id,
                        frame_id: im.frame_id,
                        rig_id: fr.rig_id,
                        camera_id: im.camera_id,
                        is_ref,
                    }
                })
                .collect();
            let const_sensor = |g: &GaugeImage| {
                g.is_ref
                    || !options.refine_sensor_from_rig
                    || sensor_block.get(&(g.rig_id, g.camera_id)).is_some_and(|&b| problem.blocks[b].constant)
            };
            let config_const = |f: FrameId| options.constant_frames.contains(&f);
            let mut image1: Option<&GaugeImage> = None;
            for g in &images {
                if config_const(g.frame_id) && const_sensor(g) {
                    match image1 {
                        None => image1 = Some(g),
                        Some(i1) if i1.frame_id != g.frame_id => return Ok("two frames already constant".into()),
                        _ => {}
                    }
                }
            }
            let mut image2: Option<(&GaugeImage, usize)> = None;
            let rfw = |f: FrameId| -> Rigid3 { pose_from_values(problem.values(frame_block[&f])) };
            for g in &images {
                match image1 {
                    None => {
                        if const_sensor(g) {
                            image1 = Some(g);
                        }
                    }
                    Some(i1) => {
                        if i1.frame_id != g.frame_id && const_sensor(g) {
                            let baseline = (rfw(i1.frame_id) * rfw(g.frame_id).inverse()).translation;
                            let mut idx = 0;
                            for k in 1..3 {
                                if baseline[k].abs() > baseline[idx].abs() {
                                    idx = k;
                                }
                            }
                            if baseline[idx].abs() > 1e-9 {
                                image2 = Some((g, idx));
                                break;
                            }
                        }
                    }
                }
            }
            let (Some(i1), Some((i2, dim))) = (image1, image2) else {
                return Ok(format!(
                    "two-cams gauge impossible, fell back to: {}",
                    fix_three_points(point_block, problem)
                ));
            };
            if !config_const(i1.frame_id) {
                problem.set_constant(frame_block[&i1.frame_id], true)?;
            }
            if !config_const(i2.frame_id) {
                problem.set_constant_coordinates(frame_block[&i2.frame_id], &[3 + dim])?;
            }
            Ok(format!(
                "frame {} (image {}) constant, translation[{dim}] of frame {} (image {}) constant",
                i1.frame_id, i1.image_id, i2.frame_id, i2.image_id
            ))
        }
    }
}

/// COLMAP's `FixGaugeWithThreePoints` (ascending point ids).
fn fix_three_points(point_block: &BTreeMap<Point3DId, BlockId>, problem: &mut Problem) -> String {
    let mut basis: Vec<Vector3<f64>> = Vec::new();
    let mut fixed = Vec::new();
    let try_add = |p: Vector3<f64>, basis: &mut Vec<Vector3<f64>>| -> bool {
        let scale = basis.iter().map(|b| b.norm()).fold(p.norm(), f64::max);
        let mut r = p;
        for b in basis.iter() {
            r -= b * (b.dot(&r) / b.norm_squared());
        }
        if r.norm() > 3.0 * f64::EPSILON * scale.max(f64::MIN_POSITIVE) * 16.0 {
            basis.push(r);
            true
        } else {
            false
        }
    };
    for (&pid, &b) in point_block {
        if basis.len() >= 3 {
            break;
        }
        if problem.blocks[b].constant {
            let v = problem.values(b);
            if try_add(Vector3::new(v[0], v[1], v[2]), &mut basis) {
                fixed.push(pid);
            }
        }
    }
    for (&pid, &b) in point_block {
        if basis.len() >= 3 {
            break;
        }
        if !problem.blocks[b].constant {
            let v = problem.values(b);
            if try_add(Vector3::new(v[0], v[1], v[2]), &mut basis) {
                problem.blocks[b].constant = true;
                fixed.push(pid);
            }
        }
    }
    if basis.len() < 3 {
        format!("three-points gauge incomplete: only {} independent points", basis.len())
    } else {
        format!("points {fixed:?} constant")
    }
}

/// `(rms real, rms virtual, failed standard projections)` at the problem's current values.
fn rms(problem: &Problem, obs: &[Obs]) -> (f64, f64, usize) {
    // Fixed chunks reduced in order: the summary RMS does not depend on the schedule.
    let parts: Vec<(f64, usize, f64, usize, usize)> = obs
        .par_chunks(super::lm::SUM_CHUNK)
        .map(|chunk| {
            chunk
                .iter()
                .map(|o| {
                    let mut params: [&[f64]; 4] = [&[]; 4];
                    for (k, &b) in o.blocks.iter().enumerate() {
                        params[k] = problem.values(b);
                    }
                    let params = &params[..o.blocks.len()];
                    let mut r = [0.0; 2];
                    let ok = o.cost.evaluate(params, &mut r, None);
                    let sq = if ok { r[0] * r[0] + r[1] * r[1] } else { 0.0 };
                    let failed = !o.virtual_ && o.cost.point_in_camera(params)[2] < f64::EPSILON;
                    if o.virtual_ {
                        (0.0, 0usize, sq, 1usize, 0usize)
                    } else {
                        (sq, 1, 0.0, 0, failed as usize)
                    }
                })
                .fold((0.0, 0, 0.0, 0, 0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2, a.3 + b.3, a.4 + b.4))
        })
        .collect();
    let (sr, nr, sv, nv, failed) =
        parts.iter().fold((0.0, 0, 0.0, 0, 0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2, a.3 + b.3, a.4 + b.4));
    let f = |s: f64, n: usize| if n == 0 { 0.0 } else { (s / n as f64).sqrt() };
    (f(sr, nr), f(sv, nv), failed)
}

/// COLMAP's `UpdatePoint3DErrors` for the given points: the mean reprojection error over the
/// track (cheirality-checked projection); observations that do not project are left out, and
/// a point none of whose observations projects gets −1 (unknown).
pub fn update_point_errors(rec: &mut Reconstruction, ids: impl Iterator<Item = Point3DId>) {
    let ids: Vec<Point3DId> = ids.collect();
    let errors: Vec<f64> = ids
        .par_iter()
        .map(|pid| {
            let p3 = &rec.points3d[pid];
            let mut sum = 0.0;
            let mut n = 0;
            for t in &p3.track {
                let Some(image) = rec.images.get(&t.image_id) else { continue };
                let Some(pose) = rec.cam_from_world(t.image_id) else { continue };
                let camera = &rec.cameras[&image.camera_id];
                if let Some(xy) = camera.img_from_cam(&pose.transform_point(&p3.xyz)) {
                    sum += (xy - image.points2d[t.point2d_idx as usize].xy).norm();
                    n += 1;
                }
            }
            if n == 0 {
                -1.0
            } else {
                sum / n as f64
            }
        })
        .collect();
    for (pid, e) in ids.iter().zip(errors) {
        if let Some(p) = rec.points3d.get_mut(pid) {
            p.error = e;
        }
    }
}

#[cfg(test)]
#[path = "bundle_adjustment_tests.rs"]
mod tests;
