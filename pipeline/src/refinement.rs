//! Stage `bundle_adjustment`: the global refinement of every motion-averaging component
//! (`gluemap_core::estimators::global_refinement`): SIFT tracks, triangulation at the global
//! poses, bundle-adjustment rounds with re-triangulation and filtering — augmented with the
//! virtual tracks of the stars' depth (`[tracks] use` has `virtual`, paper §3.4,
//! `gluemap_core::estimators::virtual_tracks`).

use std::collections::{BTreeMap, BTreeSet};

use gluemap_core::estimators::deep_tracks::{merge_deep_tracks, DeepTrackOptions, DeepTrackStats};
use gluemap_core::estimators::global_refinement::{
    refine_reconstruction_with_virtual, DeregistrationReason, GlobalRefinementOptions, RefinementSummary,
};
use gluemap_core::estimators::image_registration::{
    register_missing_images, relocalize_images, ImageRegistrationOptions, RegistrationAttempt, RelocalizationOptions,
};
use gluemap_core::estimators::motion_averaging::MergeResult;
use gluemap_core::estimators::star::StarSet;
use gluemap_core::estimators::track_mixing::PairSupport;
use gluemap_core::estimators::virtual_tracks::{build_virtual_tracks, VirtualTrackOptions, VirtualTrackStats};
use gluemap_core::optim::bundle_adjustment::{
    update_point_errors, BundleAdjustmentOptions, Gauge, IntrinsicsRefinement, VirtualTrack,
};
use gluemap_core::optim::lm::SolverOptions;
use gluemap_core::optim::loss::{BuiltinLoss, LossKind};
use gluemap_core::optim::point_refinement::bundle_adjust_and_place_short_tracks;
use gluemap_core::pipeline::config::{BundleAdjustmentConfig, PipelineConfig};
use gluemap_core::scene::{Camera, CameraId, CorrespondenceGraph, ImageId, Reconstruction};
use serde_json::{json, Value};

use crate::error::PipelineError;
use crate::progress::Progress;
use crate::star_depth::LocalStarResult;

/// The correspondence graph with the stars' deep tracks merged in (`[tracks] use` has `deep`
/// and some star has deep tracks; else None): `estimators::deep_tracks` (snapping within
/// `deep_snap_radius_px`, mixing by `min_sift_support`, seeded by `[run] seed`).
pub fn with_deep_tracks(
    graph: &CorrespondenceGraph,
    stars: &[LocalStarResult],
    cfg: &PipelineConfig,
) -> Option<(CorrespondenceGraph, DeepTrackStats)> {
    if !cfg.tracks.uses("deep") || stars.iter().all(|s| s.deep_tracks.is_empty()) {
        return None;
    }
    let tracks: Vec<_> = stars.iter().flat_map(|s| s.deep_tracks.iter().cloned()).collect();
    let options = DeepTrackOptions {
        snap_radius_px: cfg.tracks.deep_snap_radius_px,
        min_sift_support: cfg.tracks.min_sift_support as usize,
        seed: cfg.run.seed,
    };
    let mut augmented = graph.clone();
    let stats = merge_deep_tracks(&mut augmented, &tracks, &options);
    tracing::info!(
        "deep tracks: {} of {} kept ({} where SIFT supports every pair), {} observations ({} snapped to SIFT keypoints, {} new keypoints), {} matches added ({} new pairs)",
        stats.kept,
        stats.tracks,
        stats.supported_elsewhere,
        stats.observations,
        stats.snapped,
        stats.new_keypoints,
        stats.matches_added,
        stats.new_pairs
    );
    Some((augmented, stats))
}

/// `report.json`'s `deep_tracks`.
pub fn deep_stats_json(s: &DeepTrackStats) -> Value {
    json!({
        "tracks": s.tracks, "kept": s.kept, "supported_elsewhere": s.supported_elsewhere,
        "observations": s.observations, "snapped": s.snapped, "new_keypoints": s.new_keypoints,
        "unknown_images": s.unknown_images, "matches_added": s.matches_added, "new_pairs": s.new_pairs,
    })
}

/// `s_l` of every local star by its centre image, per component of `result` (star units =
/// `s_l ×` the component's units): the scale of the star's virtual points. Stars at index
/// `num_local_stars` and beyond (two-view stars added for images no local reconstruction holds)
/// have no depth and are left out.
pub fn star_scales_by_center(
    result: &MergeResult,
    set: &StarSet,
    num_local_stars: usize,
) -> Vec<BTreeMap<ImageId, f64>> {
    result
        .components
        .iter()
        .map(|c| {
            c.star_scales
                .iter()
                .filter(|(&l, _)| l < num_local_stars)
                .filter_map(|(&l, &s)| Some((set.stars[l].center_id()?, s)))
                .collect()
        })
        .collect()
}

/// The virtual tracks of every coarse model (`[tracks] use` has `virtual`; else none): the
/// stars' virtual points at their scale `s_l` (`star_scales[k]` for model `k`), mixed by the SIFT
/// support of each pair — its verified inlier matches, one per SIFT track the pair shares.
pub fn virtual_tracks_of_components(
    coarse: &[Reconstruction],
    stars: &[LocalStarResult],
    star_scales: &[BTreeMap<ImageId, f64>],
    graph: &CorrespondenceGraph,
    cfg: &PipelineConfig,
) -> Vec<(Vec<VirtualTrack>, VirtualTrackStats)> {
    let star_points: Vec<_> = stars.iter().filter_map(LocalStarResult::virtual_points).collect();
    if !cfg.tracks.uses("virtual") || star_points.is_empty() {
        return coarse.iter().map(|_| Default::default()).collect();
    }
    let support = PairSupport::from_graph(graph);
    let options = VirtualTrackOptions {
        global_fraction: cfg.tracks.virtual_global_fraction,
        max_angle_error_deg: cfg.tracks.virtual_max_angle_error_deg,
        min_angle_deg: cfg.bundle_adjustment.virtual_min_angle_deg,
        min_sift_support: cfg.tracks.min_sift_support as usize,
        max_tracks: cfg.tracks.max_virtual_tracks as usize,
        per_pair: cfg.tracks.virtual_per_pair,
        seed: cfg.run.seed,
    };
    let empty = BTreeMap::new();
    coarse
        .iter()
        .enumerate()
        .map(|(k, rec)| {
            let (tracks, stats) =
                build_virtual_tracks(rec, &star_points, star_scales.get(k).unwrap_or(&empty), &support, &options);
            tracing::info!(
                "virtual tracks of model {k}: {} tracks, {} observations from {} stars ({} candidates; {} observations off the global rays by > {}°, {} near the image plane; {} tracks where SIFT supports every pair)",
                stats.tracks,
                stats.observations,
                stats.stars,
                stats.candidates,
                stats.angle_rejected,
                options.max_angle_error_deg,
                stats.plane_rejected,
                stats.supported_elsewhere
            );
            (tracks, stats)
        })
        .collect()
}

/// One refined model, with the images the refinement de-registered.
#[derive(Debug, Clone)]
pub struct RefinedComponent {
    pub reconstruction: Reconstruction,
    /// `(name, reason)`.
    pub deregistered: Vec<(String, String)>,
    pub summary: Value,
}

impl RefinedComponent {
    /// A component read back from `<out>/sparse/<k>` (a cached run).
    pub fn from_model(reconstruction: Reconstruction) -> Self {
        Self { reconstruction, deregistered: Vec::new(), summary: Value::Null }
    }
}

/// The principal point is a model choice, made per component from the data (a nested-model
/// test): the component is refined with principal points fixed at the image centre (COLMAP's
/// default), then one more bundle adjustment frees the principal point of every eligible camera —
/// all cameras with `refine_principal_point`, else cameras with at least
/// `principal_point_min_images` registered images and a field of view of at least
/// `principal_point_min_fov_deg` (default 0: any). The freed model is kept only if it lowers the
/// RMS reprojection error by at least `principal_point_min_gain` (relative) and every freed
/// principal point stays within 10% of the image size from the centre. A principal point the data
/// do not pin down (few images, a truly centred camera) thus stays at the centre, and one that
/// they do (Strecha's fountain-P11: 8 px off centre, RMS 0.228 → lower) is estimated. The test
/// needs the right focal length: templeSparseRing (24° field of view, 17 px off centre) drifts
/// 30 px at the focal guess 768 px and lands within 5 px of the truth at the refined 1,535 px,
/// which the second pass (`second_pass_min_focal_change`) gives it.
///
/// Measured gains at the refined focal length: templeSparseRing 0.8–0.9 % (estimated), lego
/// 0.0 % (its principal point is the centre).
///
/// The default `principal_point_min_gain` is 0.4 % (a nested model always lowers the RMS, and
/// with 10⁵ observations any shift is "significant"; the question is whether it matters).
/// Measured gains on ../shared/data: fountain-P11 1.5 %, entry-P10 1.3 %, Herz-Jesus-P8 0.6 %
/// (calibrated ground truth with off-centre principal points; freeing raises AUC@1 from ≈ 66–71 to
/// 91–94) against lund_door 0.3 % and llff_fern 0.1 % (ground truth made by COLMAP with the
/// principal point at the centre; freeing it moved lund's by 22 px and cost AUC@1 98.2 → 77.3).
/// The threshold was set between those two groups, so it is fitted to 5 scenes: a held-out
/// scene near 0.4 % may be judged either way.
///
/// The gain is the adjustment's, over the tracks it adjusts (`min_track_length` views); the
/// shorter tracks are only re-placed at the new cameras. The freed model must also not raise the
/// RMS over every observation: on opensfm_lund (bench/unlabelled) a 0.6 % gain came with 18
/// two-view observations at 300–670 px, which no filter removed afterwards (every observation
/// 0.77 → 17.0 px). On the dev scenes every accepted estimate also lowers that RMS.
fn refine_with_principal_points(
    coarse: Reconstruction,
    graph: &CorrespondenceGraph,
    virtual_tracks: &mut Vec<VirtualTrack>,
    base: &GlobalRefinementOptions,
    cfg: &PipelineConfig,
) -> Result<(Reconstruction, RefinementSummary), PipelineError> {
    let ba = &cfg.bundle_adjustment;
    let mut images_per_camera: BTreeMap<CameraId, usize> = BTreeMap::new();
    for id in coarse.registered_image_ids() {
        if let Some(im) = coarse.images.get(&id) {
            *images_per_camera.entry(im.camera_id).or_default() += 1;
        }
    }
    let mut rec = coarse.clone();
    let mut summary = refine_reconstruction_with_virtual(&mut rec, graph, virtual_tracks, base)
        .map_err(|e| PipelineError::failed("bundle_adjustment", e))?;
    let bogus = bogus_cameras(&rec, &base.constant_cameras);
    let held;
    let base = if bogus.is_empty() {
        base
    } else {
        tracing::warn!(
            "camera(s) {bogus:?} ended the refinement with bogus intrinsics (COLMAP's bounds: focal length {MIN_FOCAL_LENGTH_RATIO}–{MAX_FOCAL_LENGTH_RATIO} × the longer side, |extra| ≤ {MAX_EXTRA_PARAM}, principal point in the image); refined again with them held at the averaged model's values"
        );
        let mut options = base.clone();
        options.constant_cameras.extend(bogus.iter().copied());
        held = options;
        rec = coarse;
        summary = refine_reconstruction_with_virtual(&mut rec, graph, virtual_tracks, &held)
            .map_err(|e| PipelineError::failed("bundle_adjustment", e))?;
        &held
    };
    let eligible = principal_point_candidates(&rec, &images_per_camera, &base.constant_cameras, ba);
    if eligible.is_empty() {
        return Ok((rec, summary));
    }
    let mut freed = rec.clone();
    let options = BundleAdjustmentOptions {
        refine_focal_length: ba.refine_focal_length,
        refine_principal_point: false,
        refine_extra_params: ba.refine_extra_params,
        loss: base.loss,
        constant_cameras: base.constant_cameras.clone(),
        camera_refinement: eligible
            .iter()
            .map(|&id| {
                (
                    id,
                    IntrinsicsRefinement {
                        focal_length: ba.refine_focal_length,
                        principal_point: true,
                        extra_params: ba.refine_extra_params,
                    },
                )
            })
            .collect(),
        gauge: Gauge::TwoCamsFromWorld,
        solver: SolverOptions { max_num_iterations: 2 * base.ba_max_iterations, ..SolverOptions::default() },
        min_track_length: base.ba_min_track_length,
        virtual_loss: base.virtual_loss,
        virtual_weight: base.virtual_weight,
        virtual_min_angle_deg: base.virtual_min_angle_deg,
        ..BundleAdjustmentOptions::default()
    };
    let mut freed_virtual = virtual_tracks.clone();
    let ba_summary = match bundle_adjust_and_place_short_tracks(&mut freed, &mut freed_virtual, &options) {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!("principal-point bundle adjustment failed ({e}); principal points stay at the centre");
            return Ok((rec, summary));
        }
    };
    let gain = 1.0 - ba_summary.final_rms_px / ba_summary.initial_rms_px.max(f64::MIN_POSITIVE);
    let centred = eligible.iter().all(|id| freed.cameras.get(id).is_some_and(principal_point_near_centre));
    // The gain is measured on the tracks the adjustment saw (≥ min_track_length views); the
    // shorter ones were only re-placed at the new cameras. A freed principal point that moves a
    // camera those tracks contradict (opensfm_lund: 18 two-view observations at 300–670 px after
    // a 0.6 % gain) is not kept: over every observation the model must not get worse.
    let (all_before, all_after) = (observation_rms_px(&rec), observation_rms_px(&freed));
    let accept = ba_summary.final_rms_px.is_finite()
        && accept_freed_principal_points(
            FreedPrincipalPoints { gain, all_before, all_after, centred },
            ba.refine_principal_point,
            ba.principal_point_min_gain,
        );
    tracing::info!(
        "principal point of camera(s) {eligible:?}: RMS {:.4} -> {:.4} px (gain {:.1}%; every observation {:.4} -> {:.4} px), {}",
        ba_summary.initial_rms_px,
        ba_summary.final_rms_px,
        100.0 * gain,
        all_before,
        all_after,
        if accept { "estimated" } else { "kept at the image centre" }
    );
    if !accept {
        return Ok((rec, summary));
    }
    let ids: Vec<u64> = freed.points3d.keys().copied().collect();
    update_point_errors(&mut freed, ids.into_iter());
    *virtual_tracks = freed_virtual;
    Ok((freed, summary))
}

/// COLMAP's bounds for a camera its mappers still believe (`IncrementalMapper::Options`
/// `min_focal_length_ratio`, `max_focal_length_ratio`, `max_extra_param`; [`Camera::has_bogus_params`]).
pub(crate) const MIN_FOCAL_LENGTH_RATIO: f64 = 0.1;
pub(crate) const MAX_FOCAL_LENGTH_RATIO: f64 = 10.0;
pub(crate) const MAX_EXTRA_PARAM: f64 = 1.0;

/// Whether `camera` is outside COLMAP's bounds ([`MIN_FOCAL_LENGTH_RATIO`] …).
pub(crate) fn has_bogus_intrinsics(camera: &Camera) -> bool {
    camera.has_bogus_params(MIN_FOCAL_LENGTH_RATIO, MAX_FOCAL_LENGTH_RATIO, MAX_EXTRA_PARAM)
}

/// The cameras of `rec`'s registered images, not held `constant`, whose refined intrinsics are
/// bogus. A refinement whose tracks do not determine a focal length can drive it off to an
/// affine camera (mast3r_nle_tower at 800 px: 1,601 → 1,237,690 px on 4 images with two-view
/// tracks); COLMAP's mappers then drop the images, the pipeline refines again with those
/// cameras held at the averaged model's values ([`refine_with_principal_points`]).
fn bogus_cameras(rec: &Reconstruction, constant: &BTreeSet<CameraId>) -> BTreeSet<CameraId> {
    rec.registered_image_ids()
        .into_iter()
        .filter_map(|id| rec.images.get(&id).map(|im| im.camera_id))
        .filter(|id| !constant.contains(id))
        .filter(|id| rec.cameras.get(id).is_some_and(has_bogus_intrinsics))
        .collect()
}

/// RMS reprojection error (px) over every observation of every point of `rec` (those that
/// project; NaN for a model without observations).
fn observation_rms_px(rec: &Reconstruction) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for p in rec.points3d.values() {
        for t in &p.track {
            let projected = (|| {
                let image = rec.images.get(&t.image_id)?;
                let camera = rec.cameras.get(&image.camera_id)?;
                let xy = camera.img_from_world(&rec.cam_from_world(t.image_id)?, &p.xyz)?;
                Some((xy - image.points2d.get(t.point2d_idx as usize)?.xy).norm_squared())
            })();
            if let Some(e2) = projected {
                sum += e2;
                n += 1;
            }
        }
    }
    (sum / n as f64).sqrt()
}

/// What the bundle adjustment with freed principal points did, for [`accept_freed_principal_points`].
#[derive(Debug, Clone, Copy)]
struct FreedPrincipalPoints {
    /// Relative decrease of the adjustment's RMS reprojection error (its tracks only).
    gain: f64,
    /// RMS over every observation of the model before and after (short tracks included).
    all_before: f64,
    all_after: f64,
    /// Every freed principal point within 10 % of the image size from the centre.
    centred: bool,
}

/// Whether the model with freed principal points replaces the centred one: every freed point
/// stays near the centre, and the user asked for it (`refine_all`), or it lowered the adjustment's
/// RMS reprojection error by the relative `gain ≥ min_gain` without raising the RMS over every
/// observation (NaNs never pass).
fn accept_freed_principal_points(freed: FreedPrincipalPoints, refine_all: bool, min_gain: f64) -> bool {
    freed.centred && (refine_all || (freed.gain >= min_gain && freed.all_after <= freed.all_before))
}

/// The cameras whose principal point the extra bundle adjustment frees (see
/// [`refine_with_principal_points`]): not known (`constant`), and either
/// `refine_principal_point`, or at least `principal_point_min_images` registered images
/// (`images_per_camera`) and a field of view `2·atan(max(w, h) / 2f) ≥ principal_point_min_fov_deg`
/// from the *refined* focal `f` in `rec` (the initial guess, 1.2 · max(w, h), says nothing about
/// a long lens).
fn principal_point_candidates(
    rec: &Reconstruction,
    images_per_camera: &BTreeMap<CameraId, usize>,
    constant: &BTreeSet<CameraId>,
    ba: &BundleAdjustmentConfig,
) -> BTreeSet<CameraId> {
    images_per_camera
        .iter()
        .filter(|(id, &n)| {
            let wide = rec.cameras.get(id).is_some_and(|c| {
                let half = 0.5 * c.width.max(c.height) as f64;
                2.0 * (half / c.mean_focal_length()).atan().to_degrees() >= ba.principal_point_min_fov_deg
            });
            !constant.contains(id)
                && (ba.refine_principal_point
                    || (ba.principal_point_min_images > 0 && n >= ba.principal_point_min_images as usize && wide))
        })
        .map(|(&id, _)| id)
        .collect()
}

/// A freed principal point is believed only within 10 % of the image size from the centre.
fn principal_point_near_centre(c: &Camera) -> bool {
    let [cx, cy] = c.principal_point();
    let limit = 0.1 * c.width.max(c.height) as f64;
    (cx - 0.5 * c.width as f64).abs() <= limit && (cy - 0.5 * c.height as f64).abs() <= limit
}

/// Registration passes after the first refinement of a model (each followed by a shorter
/// refinement of the model with its new images).
const MAX_REGISTRATION_PASSES: usize = 2;
/// Relocalization passes (each followed by a full refinement) of one model.
const MAX_RELOCALIZATION_PASSES: usize = 2;

/// The global refinement's options from `[bundle_adjustment]` and `[run] seed`; cameras with
/// known intrinsics stay constant unless `refine_known_intrinsics`.
fn refinement_options(
    cfg: &PipelineConfig,
    known_cameras: &BTreeSet<CameraId>,
) -> Result<GlobalRefinementOptions, PipelineError> {
    let ba = &cfg.bundle_adjustment;
    let kind: LossKind = ba.loss.parse().map_err(|e| {
        PipelineError::bad(format!(
            "[bundle_adjustment] loss = \"{}\": {e} (the refinement takes a built-in loss)",
            ba.loss
        ))
    })?;
    let loss = BuiltinLoss::new(kind, ba.loss_scale)
        .map_err(|e| PipelineError::bad(format!("[bundle_adjustment] loss_scale: {e}")))?;
    Ok(GlobalRefinementOptions {
        loss,
        ba_max_iterations: ba.max_iterations as usize,
        refine_focal_length: ba.refine_focal_length,
        refine_principal_point: ba.refine_principal_point,
        refine_extra_params: ba.refine_extra_params,
        constant_cameras: if ba.refine_known_intrinsics { BTreeSet::new() } else { known_cameras.clone() },
        ba_min_track_length: ba.min_track_length as usize,
        seed: cfg.run.seed,
        virtual_loss: {
            let kind: LossKind = ba.virtual_loss.parse().map_err(|e| {
                PipelineError::bad(format!("[bundle_adjustment] virtual_loss = \"{}\": {e}", ba.virtual_loss))
            })?;
            BuiltinLoss::new(kind, ba.virtual_loss_scale)
                .map_err(|e| PipelineError::bad(format!("[bundle_adjustment] virtual_loss_scale: {e}")))?
        },
        virtual_weight: ba.virtual_weight,
        virtual_min_angle_deg: ba.virtual_min_angle_deg,
        ..GlobalRefinementOptions::default()
    })
}

/// Refines every component (≥ 3 images), largest (by registered images) first; with
/// `bundle_adjustment.register_missing_images`, the images no coarse model holds are then
/// registered against each refined model's points
/// (`gluemap_core::estimators::image_registration`) and the model refined again with them.
pub fn refine_components(
    coarse: Vec<Reconstruction>,
    virtual_tracks: Vec<(Vec<VirtualTrack>, VirtualTrackStats)>,
    graph: &CorrespondenceGraph,
    cfg: &PipelineConfig,
    known_cameras: &BTreeSet<CameraId>,
    progress: Progress,
) -> Result<Vec<RefinedComponent>, PipelineError> {
    let ba = &cfg.bundle_adjustment;
    let options = refinement_options(cfg, known_cameras)?;
    let bar = progress.bar("bundle_adjustment", coarse.len() as u64, "models");
    let mut out = Vec::with_capacity(coarse.len());
    // Images no coarse model holds (the view graph or the averaging dropped them) may still be
    // registered against a refined model's points; each goes to the first (largest) model
    // that takes it.
    let mut unplaced: BTreeSet<ImageId> = graph.images.keys().copied().collect();
    for c in &coarse {
        for id in c.registered_image_ids() {
            unplaced.remove(&id);
        }
    }
    let mut virtual_tracks = virtual_tracks.into_iter();
    for coarse_rec in coarse {
        let (mut virtual_k, virtual_stats) = virtual_tracks.next().unwrap_or_default();
        let names: Vec<String> = coarse_rec
            .registered_image_ids()
            .iter()
            .filter_map(|id| coarse_rec.images.get(id).map(|im| im.name.clone()))
            .collect();
        // A component the refinement cannot finish (every point filtered out of a small,
        // weakly matched model) is left out with the reason; the other models are still written.
        let (mut rec, mut summary) =
            match refine_with_principal_points(coarse_rec, graph, &mut virtual_k, &options, cfg) {
                Ok(r) => r,
                Err(e) => {
                    tracing::warn!(
                        "a component of {} images could not be refined and is not written: {e}",
                        names.len()
                    );
                    let reason = format!("its model could not be refined: {e}");
                    out.push(RefinedComponent {
                        reconstruction: Reconstruction::new(),
                        deregistered: names.into_iter().map(|n| (n, reason.clone())).collect(),
                        summary: json!({"error": e.to_string()}),
                    });
                    bar.inc(1);
                    continue;
                }
            };
        // De-registrations of every refinement of this model (a later pass reports only its own).
        let mut deregistered: BTreeMap<ImageId, (String, String)> = BTreeMap::new();
        let mut note_deregistered = |summary: &RefinementSummary, unplaced: &mut BTreeSet<ImageId>| {
            for d in &summary.deregistered_images {
                let reason = match &d.reason {
                    DeregistrationReason::TooFewObservations { num_observations, min_required } => format!(
                        "de-registered by the refinement: {num_observations} observations survived (< {min_required})"
                    ),
                };
                deregistered.insert(d.image_id, (d.name.clone(), reason));
                // With the other views' points it may still register.
                unplaced.insert(d.image_id);
            }
        };
        note_deregistered(&summary, &mut unplaced);
        let mut late: Vec<Value> = Vec::new();
        if ba.register_missing_images {
            let registration = ImageRegistrationOptions { seed: cfg.run.seed, ..ImageRegistrationOptions::default() };
            // Each pass registers what the current points allow; the refinement then
            // triangulates the new views' tracks, which may let a further image in.
            for _pass in 0..MAX_REGISTRATION_PASSES {
                let candidates: Vec<ImageId> = unplaced.iter().copied().collect();
                let attempts = register_missing_images(&mut rec, graph, &candidates, &registration);
                let added: Vec<&RegistrationAttempt> = attempts.iter().filter(|a| a.registered).collect();
                if added.is_empty() {
                    break;
                }
                for a in &added {
                    unplaced.remove(&a.image_id);
                    tracing::info!(
                        "registered {} against the model ({} of {} 2D-3D correspondences)",
                        a.name,
                        a.num_inliers,
                        a.num_correspondences
                    );
                    late.push(
                        json!({"name": a.name, "inliers": a.num_inliers, "correspondences": a.num_correspondences}),
                    );
                }
                let again = GlobalRefinementOptions { num_rounds: 2, ..options.clone() };
                (rec, summary) = refine_with_principal_points(rec, graph, &mut virtual_k, &again, cfg)?;
                note_deregistered(&summary, &mut unplaced);
            }
        }
        // Registered images whose matches fit another pose far better than the refined one
        // (`relocalize_images`): moved there, and the model refined again from its tracks.
        let mut relocalized: Vec<Value> = Vec::new();
        if ba.relocalize_images {
            let relocalization = RelocalizationOptions {
                registration: ImageRegistrationOptions { seed: cfg.run.seed, ..ImageRegistrationOptions::default() },
                ..RelocalizationOptions::default()
            };
            for _pass in 0..MAX_RELOCALIZATION_PASSES {
                let moved = relocalize_images(&mut rec, graph, &relocalization);
                if moved.is_empty() {
                    break;
                }
                for m in &moved {
                    tracing::info!(
                        "relocalized {}: {} of {} 2D-3D correspondences fit a pose {:.1}° away ({} observations before)",
                        m.name,
                        m.num_inliers,
                        m.num_correspondences,
                        m.rotation_change_deg,
                        m.num_observations
                    );
                    relocalized.push(json!({
                        "name": m.name,
                        "observations_before": m.num_observations,
                        "correspondences": m.num_correspondences,
                        "inliers": m.num_inliers,
                        "rotation_change_deg": m.rotation_change_deg,
                    }));
                }
                (rec, summary) = refine_with_principal_points(rec, graph, &mut virtual_k, &options, cfg)?;
                note_deregistered(&summary, &mut unplaced);
            }
        }
        for id in rec.registered_image_ids() {
            deregistered.remove(&id);
            unplaced.remove(&id);
        }
        for line in summary.lines() {
            tracing::debug!("refinement: {line}");
        }
        let deregistered: Vec<(String, String)> = deregistered.into_values().collect();
        let json = json!({
            "registered": summary.num_registered_images,
            "points": summary.num_points,
            "observations": summary.num_observations,
            "mean_track_length": summary.mean_track_length,
            "mean_reprojection_error_px": summary.mean_reprojection_error_px,
            "fraction_tracks_triangulated": summary.fraction_tracks_triangulated,
            "converged": summary.converged,
            "registered_after_averaging": late,
            "relocalized": relocalized,
            "virtual_tracks": {
                "stars": virtual_stats.stars,
                "candidates": virtual_stats.candidates,
                "built": virtual_stats.tracks,
                "built_observations": virtual_stats.observations,
                "angle_rejected_observations": virtual_stats.angle_rejected,
                "plane_rejected_observations": virtual_stats.plane_rejected,
                "supported_elsewhere": virtual_stats.supported_elsewhere,
                "pair_supported_observations": virtual_stats.pair_supported_observations,
                "final": summary.num_virtual_tracks,
                "final_observations": summary.num_virtual_observations,
            },
            "rounds": summary.rounds.len(),
            "seconds": summary.total_time_s,
        });
        bar.inc(1);
        if rec.registered_image_ids().len() >= 3 {
            out.push(RefinedComponent { reconstruction: rec, deregistered, summary: json });
        } else {
            let names: Vec<(String, String)> = rec
                .images
                .values()
                .map(|im| (im.name.clone(), "its model kept fewer than 3 images after the refinement".to_string()))
                .collect();
            tracing::warn!("a component fell below 3 images in the refinement and is not written");
            out.push(RefinedComponent { reconstruction: Reconstruction::new(), deregistered: names, summary: json });
        }
    }
    bar.finish();
    out.retain(|c| !c.reconstruction.images.is_empty() || !c.deregistered.is_empty());
    out.sort_by_key(|c| std::cmp::Reverse(c.reconstruction.registered_image_ids().len()));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use gluemap_core::scene::CameraModelId;

    fn camera(id: CameraId, focal: f64, cx: f64, cy: f64) -> Camera {
        Camera {
            camera_id: id,
            model: CameraModelId::SimpleRadial,
            width: 1000,
            height: 800,
            params: vec![focal, cx, cy, 0.0],
            has_prior_focal_length: false,
        }
    }

    #[test]
    fn principal_points_are_freed_for_well_covered_unknown_cameras_only() {
        let mut rec = Reconstruction::new();
        // 1: wide (2·atan(500/800) = 64°), 10 images → freed.
        // 2: 24° field of view (f = 2350), 10 images → freed at the default (any field of view;
        //    templeSparseRing's case), fixed with principal_point_min_fov_deg = 40.
        // 3: wide but 5 images → fixed.   4: wide, 10 images, known intrinsics → fixed.
        for (id, f) in [(1, 800.0), (2, 2350.0), (3, 800.0), (4, 800.0)] {
            rec.cameras.insert(id, camera(id, f, 500.0, 400.0));
        }
        let images: BTreeMap<CameraId, usize> = [(1, 10), (2, 10), (3, 5), (4, 10)].into_iter().collect();
        let constant: BTreeSet<CameraId> = [4].into_iter().collect();
        let ba = BundleAdjustmentConfig::default();
        let got = principal_point_candidates(&rec, &images, &constant, &ba);
        assert_eq!(got, [1, 2].into_iter().collect::<BTreeSet<_>>());
        let wide_only = BundleAdjustmentConfig { principal_point_min_fov_deg: 40.0, ..ba.clone() };
        assert_eq!(principal_point_candidates(&rec, &images, &constant, &wide_only), [1].into_iter().collect());
        // refine_principal_point frees every camera that is not known.
        let all = BundleAdjustmentConfig { refine_principal_point: true, ..ba.clone() };
        assert_eq!(principal_point_candidates(&rec, &images, &constant, &all), [1, 2, 3].into_iter().collect());
        // principal_point_min_images = 0 is COLMAP's convention: never freed.
        let never = BundleAdjustmentConfig { principal_point_min_images: 0, ..ba };
        assert!(principal_point_candidates(&rec, &images, &constant, &never).is_empty());
    }

    #[test]
    fn freed_principal_points_are_kept_only_for_a_gain_that_holds_over_every_observation() {
        let min = BundleAdjustmentConfig::default().principal_point_min_gain;
        assert_eq!(min, 0.004);
        // The measured gains of docs/benchmarks.md run 3: kept for fountain, entry and Herz-Jesus,
        // not for lund_door and llff_fern.
        let freed = |gain: f64| FreedPrincipalPoints { gain, all_before: 0.5, all_after: 0.49, centred: true };
        for (gain, kept) in [(0.015, true), (0.013, true), (0.006, true), (0.003, false), (0.001, false)] {
            assert_eq!(accept_freed_principal_points(freed(gain), false, min), kept, "gain {gain}");
        }
        assert!(!accept_freed_principal_points(freed(f64::NAN), false, min));
        let off_centre = FreedPrincipalPoints { centred: false, ..freed(0.05) };
        assert!(!accept_freed_principal_points(off_centre, false, min), "off-centre is never kept");
        assert!(accept_freed_principal_points(freed(-0.01), true, min), "refine_principal_point frees them");
        // opensfm_lund: a 0.6 % gain on the adjusted tracks while two-view observations the
        // adjustment did not see went to 300–670 px (every observation 0.77 -> 17.0 px).
        let worse_elsewhere = FreedPrincipalPoints { gain: 0.006, all_before: 0.773, all_after: 17.04, centred: true };
        assert!(!accept_freed_principal_points(worse_elsewhere, false, min));
        let nan_elsewhere = FreedPrincipalPoints { all_after: f64::NAN, ..worse_elsewhere };
        assert!(!accept_freed_principal_points(nan_elsewhere, false, min));
    }

    #[test]
    fn a_component_that_cannot_be_refined_is_left_out_with_the_reason() {
        // Three registered views without a single match: nothing triangulates.
        let mut graph = CorrespondenceGraph::default();
        let mut coarse = Reconstruction::new();
        graph.cameras.insert(1, camera(1, 800.0, 500.0, 400.0));
        coarse.cameras.insert(1, camera(1, 800.0, 500.0, 400.0));
        for id in 1..=3u32 {
            let name = format!("{id}.png");
            graph.images.insert(
                id,
                gluemap_core::scene::GraphImage { image_id: id, name: name.clone(), camera_id: 1, keypoints: vec![] },
            );
            let image = gluemap_core::scene::Image { image_id: id, name, camera_id: 1, frame_id: 0, points2d: vec![] };
            let pose = gluemap_core::scene::Rigid3::new(
                nalgebra::UnitQuaternion::identity(),
                nalgebra::Vector3::new(id as f64, 0.0, 0.0),
            );
            coarse.add_image_with_trivial_frame(image, Some(pose));
        }
        let cfg = PipelineConfig::default();
        let out = refine_components(vec![coarse], Vec::new(), &graph, &cfg, &BTreeSet::new(), Progress::hidden())
            .expect("a failed component is not a failed run");
        assert_eq!(out.len(), 1);
        assert!(out[0].reconstruction.images.is_empty());
        assert_eq!(out[0].deregistered.len(), 3);
        assert!(out[0].deregistered[0].1.contains("could not be refined"), "{:?}", out[0].deregistered);
    }

    #[test]
    fn the_rms_over_every_observation_counts_each_observation_once() {
        use gluemap_core::scene::{Image, Point2D, Point3D, Rigid3, TrackElement};
        let mut rec = Reconstruction::new();
        rec.cameras.insert(1, camera(1, 800.0, 500.0, 400.0));
        // (0, 0, 5) projects to the principal point (500, 400) in both identity cameras; the
        // observations are 3 px and 4 px away: RMS √((9 + 16) / 2).
        for (id, xy) in [(1u32, [503.0, 400.0]), (2, [500.0, 404.0])] {
            let points2d = vec![Point2D { xy: nalgebra::Vector2::new(xy[0], xy[1]), point3d_id: Some(1) }];
            let image = Image { image_id: id, name: format!("{id}.png"), camera_id: 1, frame_id: 0, points2d };
            rec.add_image_with_trivial_frame(image, Some(Rigid3::identity()));
        }
        let track = vec![TrackElement { image_id: 1, point2d_idx: 0 }, TrackElement { image_id: 2, point2d_idx: 0 }];
        rec.points3d
            .insert(1, Point3D { xyz: nalgebra::Vector3::new(0.0, 0.0, 5.0), color: [0; 3], error: -1.0, track });
        assert!((observation_rms_px(&rec) - 12.5f64.sqrt()).abs() < 1e-9, "{}", observation_rms_px(&rec));
        rec.points3d.clear();
        assert!(observation_rms_px(&rec).is_nan(), "no observation: NaN, which no acceptance passes");
    }

    #[test]
    fn cameras_refined_to_bogus_intrinsics_are_found_unless_held_constant() {
        let mut rec = Reconstruction::new();
        rec.cameras.insert(1, camera(1, 800.0, 500.0, 400.0));
        rec.cameras.insert(2, camera(2, 1_237_689.6, 500.0, 400.0));
        rec.cameras.insert(3, camera(3, 1e7, 500.0, 400.0)); // no registered image
        for (id, cam) in [(1u32, 1u32), (2, 2), (3, 1)] {
            let image = gluemap_core::scene::Image {
                image_id: id,
                name: format!("{id}.png"),
                camera_id: cam,
                frame_id: 0,
                points2d: vec![],
            };
            rec.add_image_with_trivial_frame(image, Some(gluemap_core::scene::Rigid3::identity()));
        }
        assert_eq!(bogus_cameras(&rec, &BTreeSet::new()), BTreeSet::from([2]));
        assert!(bogus_cameras(&rec, &BTreeSet::from([2])).is_empty(), "a camera held constant is the user's");
        assert!(!has_bogus_intrinsics(&camera(1, 800.0, 500.0, 400.0)));
    }

    #[test]
    fn a_freed_principal_point_is_kept_within_ten_percent_of_the_centre() {
        assert!(principal_point_near_centre(&camera(1, 800.0, 500.0, 400.0)));
        assert!(principal_point_near_centre(&camera(1, 800.0, 599.0, 301.0)));
        assert!(!principal_point_near_centre(&camera(1, 800.0, 601.0, 400.0)));
        assert!(!principal_point_near_centre(&camera(1, 800.0, 500.0, 299.0)));
    }

    /// `[bundle_adjustment]` reaches the refinement: the virtual weight (pipeline default 0.01,
    /// not the engine's 1), the losses, and the known cameras held constant.
    #[test]
    fn bundle_adjustment_keys_reach_the_refinement_options() {
        let known: BTreeSet<CameraId> = [3].into_iter().collect();
        let mut cfg = PipelineConfig::default();
        let o = refinement_options(&cfg, &known).unwrap();
        assert_eq!(o.virtual_weight, 0.01);
        assert_eq!(o.constant_cameras, known);
        cfg.bundle_adjustment.virtual_weight = 0.25;
        cfg.bundle_adjustment.virtual_loss = "cauchy".into();
        cfg.bundle_adjustment.refine_known_intrinsics = true;
        let o = refinement_options(&cfg, &known).unwrap();
        assert_eq!(o.virtual_weight, 0.25);
        assert_eq!(o.virtual_loss.kind, LossKind::Cauchy);
        assert!(o.constant_cameras.is_empty());
        cfg.bundle_adjustment.virtual_loss = "nope".into();
        let e = refinement_options(&cfg, &known).unwrap_err().to_string();
        assert!(e.contains("virtual_loss"), "{e}");
    }
}
