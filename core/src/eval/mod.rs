//! Pose-accuracy evaluation of an estimated [`Reconstruction`] — or of several estimated
//! components (sub-models) — against a ground truth: relative-pose AUC under four named
//! protocols, plus the absolute trajectory error (ATE).
//!
//! Images are matched **by name**. The ground-truth images are those with a pose in the
//! ground truth (`total`); `registered` counts those that also have a pose in the estimate
//! (in at least one component). Estimated images whose name is not in the ground truth are
//! ignored. Every protocol orders images by name. Poses are `cam_from_world`
//! ([`Reconstruction::cam_from_world`], rigs included); errors are in degrees, AUCs in percent.
//!
//! # Protocols
//!
//! * [`Protocol::Colmap`] (`colmap`, the default): all unordered pairs `i < j` of ground-truth
//!   images (`n = N(N−1)/2`). A pair's error is `max(rotation, translation)` of the relative
//!   pose `j_from_i` ([`pose_error::colmap_pair_error`]): the angle of `R_rel^est R_rel^gtᵀ` and
//!   the angle between the translation directions (not sign-invariant). A pair with an image
//!   unregistered in the estimate scores 180°. `AUC@t` is COLMAP's own benchmark AUC
//!   (`compute_auc` of COLMAP's `benchmark/reconstruction/evaluation/utils.py`): the
//!   trapezoidal integral of the polyline through `(0, 0)` and `(e_k, (k+1)/n)` of the sorted
//!   errors, up to `t`, divided by `t` ([`auc::auc_colmap`]).
//! * [`Protocol::ColmapStep`] (`colmap-step`): the same pairs and errors, with the exact
//!   integral of the recall step function over `[0, t]` divided by `t`
//!   ([`auc::auc_exact`]); lower than `colmap` by `100 · max{e ≤ t} / (2 n t)` points.
//! * [`Protocol::Vggt`] (`vggt`): VGGT's evaluation (facebookresearch/vggt,
//!   `evaluation/test_co3d.py`): unordered pairs of images registered in both models only,
//!   VGGT's rotation and sign-invariant translation angles on `i1_from_i2`
//!   ([`pose_error::vggt_pair_error`]), and `calculate_auc_np`'s 1° histogram
//!   ([`auc::auc_vggt_histogram`]); thresholds must be whole degrees. VGGT's published
//!   evaluation branch formed `T_i1⁻¹ T_i2` from world-to-camera poses after aligning both
//!   trajectories to their first camera (facebookresearch/vggt issue #229), which is not a
//!   relative pose; we use the relative pose `T_i1 T_i2⁻¹` that its w2c docstring describes,
//!   so the result does not depend on which image comes first. Fewer than 2 common images → AUC 0.
//! * [`Protocol::GluemapRef`] (`gluemap-ref`): the official GLUEMAP `benchmark/evaluate.py`
//!   (design notes, reference-notes.md §24), **kept only to compare with the paper's numbers**:
//!   images registered in both models only (unregistered images are ignored, not penalised), all
//!   `N²` ordered pairs including the `N` self pairs (error 0) — so every pair is counted twice
//!   and the self pairs inflate the AUC for small `N` —, the error formulas of
//!   [`pose_error::gluemap_ref_pair_error`] and the trapezoidal AUC of [`auc::auc_trapezoid`].
//!   The rotation error of `(j, i)` is taken from `(i, j)` (they are equal in exact
//!   arithmetic), because the trapezoidal rule jumps at ties and rounding would otherwise
//!   split them.
//!   Fewer than 2 common images → no errors, AUC 0.
//!
//! # Several components
//!
//! A mapper may return several disconnected models (`sparse/0`, `sparse/1`, …).
//! [`evaluate_components`] scores them together the way COLMAP's benchmark does
//! (`benchmark/reconstruction/evaluation/utils.py`: `process_scene` loads every sub-model,
//! `compute_grouped_rel_errors` keeps them separate, each in its own gauge):
//!
//! * `colmap` / `colmap-step`: a GT pair `(i, j)` gets one error per component that registers
//!   **both** images (relative pose within that component — an image registered in two
//!   components contributes an entry for each, as COLMAP's multiset of estimated edges does);
//!   a pair that no single component holds (across components, or with an unregistered image)
//!   gets one entry of 180°. With one component this is exactly the single-model rule.
//! * `registered` is the number of GT images registered in at least one component (COLMAP's
//!   `num_reg_images`, the union of names); `components` is the number of components given and
//!   `largest_component` the most images with a pose in one of them (all names, as COLMAP's
//!   `largest_component = max num_images`).
//! * `vggt`, `gluemap-ref` and the ATE ignore unregistered images rather than penalise them, so
//!   there is no cross-component rule to follow; they use the **primary** component only: the
//!   one registering the most GT images (ties: the first given). Images of the other
//!   components count as unregistered for them.
//!
//! Differences from COLMAP's current benchmark that remain (the single-model protocol is
//! unchanged): COLMAP scores *ordered* pairs (each unordered pair twice, the translation angle
//! once in each camera's frame) and gives 180° to pairs of registered images that are not in
//! the ground truth; here pairs are unordered and non-GT images are ignored.
//!
//! # ATE
//!
//! Over images registered in both models (the primary component): Umeyama Sim(3) alignment of
//! the estimated camera centres to the ground-truth ones ([`umeyama::umeyama`]), then
//! RMSE/mean/median of the position error (ground-truth units) and of the rotation error after
//! alignment ([`ate::compute_ate`]). It is absent (with the reason in [`EvalReport::ate_error`])
//! for fewer than 3 common images or collinear centres.

pub mod ate;
pub mod auc;
pub mod error;
pub mod pose_error;
pub mod protocol;
pub mod report;
pub mod stats;
pub mod umeyama;

use std::collections::HashMap;

pub use ate::AteReport;
pub use error::{EvalError, Model};
pub use pose_error::PairError;
pub use protocol::Protocol;
pub use report::EvalReport;
pub use umeyama::{umeyama, UmeyamaError};

use crate::scene::{Reconstruction, Rigid3};

/// The thresholds reported when none are asked for: 1°, 3°, 5° (GLUEMAP's ETH3D numbers).
pub const DEFAULT_THRESHOLDS_DEG: [f64; 3] = [1.0, 3.0, 5.0];

/// One ground-truth image and its estimated pose in each component (`est[c]`, None where
/// component `c` does not register it).
#[derive(Debug, Clone)]
struct Matched {
    gt: Rigid3,
    est: Vec<Option<Rigid3>>,
}

impl Matched {
    fn is_registered(&self) -> bool {
        self.est.iter().any(Option::is_some)
    }
}

/// Name → image id over all images of a model, rejecting duplicate names.
fn names(rec: &Reconstruction, model: Model) -> Result<HashMap<&str, u32>, EvalError> {
    let mut out: HashMap<&str, u32> = HashMap::with_capacity(rec.images.len());
    for image in rec.images.values() {
        if let Some(&first_id) = out.get(image.name.as_str()) {
            return Err(EvalError::DuplicateImageName {
                model,
                name: image.name.clone(),
                first_id,
                second_id: image.image_id,
            });
        }
        out.insert(image.name.as_str(), image.image_id);
    }
    Ok(out)
}

fn finite_pose(rec: &Reconstruction, image_id: u32, model: Model) -> Result<Option<Rigid3>, EvalError> {
    match rec.cam_from_world(image_id) {
        Some(p) if !p.is_finite() => Err(EvalError::NonFinitePose {
            model,
            image_id,
            name: rec.images.get(&image_id).map(|im| im.name.clone()).unwrap_or_default(),
        }),
        other => Ok(other),
    }
}

/// The ground-truth images with a pose, sorted by name, with their estimated poses in every
/// component.
fn match_images(gt: &Reconstruction, components: &[Reconstruction]) -> Result<Vec<Matched>, EvalError> {
    let _ = names(gt, Model::GroundTruth)?;
    let est_ids: Vec<HashMap<&str, u32>> =
        components.iter().map(|est| names(est, Model::Estimate)).collect::<Result<_, _>>()?;
    let mut out: Vec<(&str, Matched)> = Vec::new();
    for image in gt.images.values() {
        let Some(gt_pose) = finite_pose(gt, image.image_id, Model::GroundTruth)? else { continue };
        let mut est_poses = Vec::with_capacity(components.len());
        for (est, ids) in components.iter().zip(&est_ids) {
            est_poses.push(match ids.get(image.name.as_str()) {
                Some(&id) => finite_pose(est, id, Model::Estimate)?,
                None => None,
            });
        }
        out.push((image.name.as_str(), Matched { gt: gt_pose, est: est_poses }));
    }
    out.sort_by(|a, b| a.0.cmp(b.0));
    Ok(out.into_iter().map(|(_, m)| m).collect())
}

fn check_thresholds(protocol: Protocol, thresholds_deg: &[f64]) -> Result<(), EvalError> {
    for (index, &value) in thresholds_deg.iter().enumerate() {
        if !value.is_finite() || value <= 0.0 {
            return Err(EvalError::InvalidThreshold { index, value });
        }
        if thresholds_deg[..index].contains(&value) {
            return Err(EvalError::DuplicateThreshold { index, value });
        }
        if protocol == Protocol::Vggt && (value.fract() != 0.0 || value > u32::MAX as f64) {
            return Err(EvalError::NonIntegerThreshold { index, value });
        }
    }
    Ok(())
}

/// `(gt, est)` of the GT images registered in component `primary` (none without one).
fn common_poses(matched: &[Matched], primary: Option<usize>) -> Vec<(Rigid3, Rigid3)> {
    let Some(c) = primary else { return Vec::new() };
    matched.iter().filter_map(|m| m.est[c].map(|e| (m.gt, e))).collect()
}

/// The component registering the most GT images (ties: the first); None without components.
fn primary_component(matched: &[Matched], n_components: usize) -> Option<usize> {
    (0..n_components)
        .map(|c| (c, matched.iter().filter(|m| m.est[c].is_some()).count()))
        .fold(None, |best: Option<(usize, usize)>, (c, n)| match best {
            Some((_, best_n)) if best_n >= n => best,
            _ => Some((c, n)),
        })
        .map(|(c, _)| c)
}

/// The protocol's error entries (see the [module documentation](self)).
fn pair_errors(protocol: Protocol, matched: &[Matched], primary: Option<usize>) -> Vec<PairError> {
    let common = common_poses(matched, primary);
    let mut out = Vec::new();
    match protocol {
        Protocol::Colmap | Protocol::ColmapStep => {
            for (i, a) in matched.iter().enumerate() {
                for b in &matched[i + 1..] {
                    let before = out.len();
                    for (ea, eb) in a.est.iter().zip(&b.est) {
                        if let (Some(ea), Some(eb)) = (ea, eb) {
                            out.push(pose_error::colmap_pair_error(&a.gt, &b.gt, ea, eb));
                        }
                    }
                    if out.len() == before {
                        out.push(PairError::FAILED);
                    }
                }
            }
        }
        Protocol::Vggt => {
            for (i, (ga, ea)) in common.iter().enumerate() {
                for (gb, eb) in &common[i + 1..] {
                    out.push(pose_error::vggt_pair_error(ga, gb, ea, eb));
                }
            }
        }
        Protocol::GluemapRef => {
            let n = common.len();
            if n >= 2 {
                for (gi, ei) in &common {
                    for (gj, ej) in &common {
                        out.push(pose_error::gluemap_ref_pair_error(gi, gj, ei, ej));
                    }
                }
                // The rotation errors of (i, j) and (j, i) are equal (‖Aᵀ − Bᵀ‖_F = ‖A − B‖_F),
                // but not always bit for bit in floating point. The trapezoidal AUC is
                // discontinuous at ties (a 1-ulp split moves it by up to gap / (2 N² t)), so the
                // value of the upper triangle is used for both, keeping the exact ties.
                for i in 0..n {
                    for j in 0..i {
                        out[i * n + j].rotation_deg = out[j * n + i].rotation_deg;
                    }
                }
            }
        }
    }
    out
}

/// Evaluates `est` against `gt` under `protocol` at `thresholds_deg` (each finite and > 0,
/// no duplicates; whole degrees for [`Protocol::Vggt`]). One component:
/// [`evaluate_components`] with `&[est]`.
pub fn evaluate(
    gt: &Reconstruction,
    est: &Reconstruction,
    protocol: Protocol,
    thresholds_deg: &[f64],
) -> Result<EvalReport, EvalError> {
    evaluate_components(gt, std::slice::from_ref(est), protocol, thresholds_deg)
}

/// Evaluates an estimate made of `components` (disconnected sub-models, each in its own
/// gauge, e.g. `sparse/0`, `sparse/1`, …) against `gt`, as COLMAP's benchmark merges
/// sub-models (see [Several components](self#several-components)). No components at all is
/// an estimate that registers nothing.
pub fn evaluate_components(
    gt: &Reconstruction,
    components: &[Reconstruction],
    protocol: Protocol,
    thresholds_deg: &[f64],
) -> Result<EvalReport, EvalError> {
    check_thresholds(protocol, thresholds_deg)?;
    let matched = match_images(gt, components)?;
    let total = matched.len();
    if total < 2 {
        return Err(EvalError::TooFewGroundTruthImages { registered: total });
    }
    let registered = matched.iter().filter(|m| m.is_registered()).count();
    let primary = primary_component(&matched, components.len());
    let largest_component = components
        .iter()
        .map(|c| c.images.keys().filter(|&&id| c.cam_from_world(id).is_some()).count())
        .max()
        .unwrap_or(0);

    let errors = pair_errors(protocol, &matched, primary);
    let maxes: Vec<f64> = errors.iter().map(PairError::max).collect();
    let auc = thresholds_deg
        .iter()
        .map(|&t| {
            let a = match protocol {
                Protocol::Colmap => auc::auc_colmap(&maxes, t),
                Protocol::ColmapStep => auc::auc_exact(&maxes, t),
                Protocol::Vggt => auc::auc_vggt_histogram(&maxes, t as u32),
                Protocol::GluemapRef => auc::auc_trapezoid(&maxes, t),
            };
            (t, a)
        })
        .collect();
    let rot: Vec<f64> = errors.iter().map(|e| e.rotation_deg).collect();
    let tr: Vec<f64> = errors.iter().map(|e| e.translation_deg).collect();

    let common = common_poses(&matched, primary);
    let (ate, ate_error) = match ate::compute_ate(&common) {
        Ok(a) => (Some(a), None),
        Err(e) => (None, Some(e)),
    };

    Ok(EvalReport {
        protocol,
        registered,
        total,
        auc,
        n_pairs: errors.len(),
        median_rotation_error_deg: stats::median(&rot),
        median_translation_error_deg: stats::median(&tr),
        ate,
        ate_error,
        components: components.len(),
        largest_component,
    })
}

#[cfg(test)]
mod tests;
