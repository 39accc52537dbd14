//! Two-view geometry of an image pair from its feature matches: COLMAP's
//! `EstimateTwoViewGeometry` (`colmap/estimators/two_view_geometry.cc`) with pycolmap 4.2.1's
//! `TwoViewGeometryOptions()` defaults.
//!
//! * Fewer matches than `min_num_inliers` → `DEGENERATE`.
//! * `force_H_use` → homography only (`EstimateCalibratedHomography`).
//! * Both cameras have a prior focal length → `EstimateCalibratedTwoViewGeometry`: LO-RANSAC of
//!   `E` (5-point minimal and local) on normalized coordinates with threshold
//!   `(max_error / f̄₁ + max_error / f̄₂) / 2` (COLMAP's `CamFromImgThreshold`), `F` (7-point
//!   minimal, 8-point local) and `H` (4-point DLT) on pixels; otherwise
//!   `EstimateUncalibratedTwoViewGeometry` (`F` and `H` only).
//! * `F` and `H` hypotheses are ranked by MSAC (COLMAP 4.2's `MEstimatorSupportMeasurer`:
//!   smallest `Σ min(r_i, max_error²)`), not by inlier count.
//! * `use_sampson_refinement`: the LO step of the `F` LO-RANSAC refines the current best `F` on
//!   its inliers by Sampson error (COLMAP's `FundamentalMatrixSampsonEstimator`, see
//!   [`FundamentalSampsonLocal`]) and the LO-RANSAC model is stored unchanged; the final `E` is
//!   refined on its inliers ([`refine_sampson`]) and its inliers recomputed (the refined model
//!   replaces the RANSAC one unless it keeps fewer than half of the inliers).
//! * `polish` (gluemap, not COLMAP; on by default): after LO-RANSAC the final `E` and `F` are
//!   polished by a Cauchy-weighted Sampson refinement ([`polish_epipolar`]) and their inliers
//!   recomputed at `max_error`, before the decision below. Measured on the scenes of
//!   ../shared/data (bench/frontend/seeds.py), it raises the relative-pose AUC@5 of the stored
//!   models above COLMAP's (bench/frontend/results.md).
//! * Decision (calibrated): `E` succeeded, `n_E / n_F > min_E_F_inlier_ratio` and
//!   `n_E ≥ min_num_inliers` → `CALIBRATED` with the inliers of the larger of `E`/`F`, or
//!   `PLANAR_OR_PANORAMIC` if `n_H / n_E > max_H_inlier_ratio` (taking `H`'s inliers when more);
//!   else `F` succeeded with enough inliers → `UNCALIBRATED` (`PLANAR_OR_PANORAMIC` if
//!   `n_H / n_F > max_H_inlier_ratio`); else `H` with enough inliers → `PLANAR_OR_PANORAMIC`;
//!   else `DEGENERATE`.
//! * Watermark (`DetectWatermarkMatches`): see [`detect_watermark`].
//! * The relative pose (`cam2_from_cam1`, median triangulation angle) is computed from `E` (or
//!   `E = K₂ᵀ F K₁` when no `E` was estimated) for `CALIBRATED` pairs always and for every valid
//!   configuration when `compute_relative_pose` is set.

use nalgebra::{Matrix3, Vector2};

use super::config::TwoViewGeometryConfig;
use super::epipolar_polish::{polish_epipolar, EpipolarPolishOptions};
use super::essential::EssentialFivePoint;
use super::fundamental::{FundamentalEightPoint, FundamentalSevenPoint};
use super::homography::HomographyDlt;
use super::ransac::{Estimator, Ransac, RansacOptions, RansacReport, Support, SupportMeasure};
use super::relative_pose::{calibration_matrix, essential_from_fundamental, normalized_matches, pose_from_essential};
use super::sampson::squared_sampson_error;
use super::sampson_refine::{refine_sampson, EpipolarKind, FundamentalSampsonLocal, SampsonRefineOptions};
use super::translation::Translation2;
use crate::scene::{Camera, Rigid3};

/// COLMAP's `TwoViewGeometryOptions`; [`Default`] = pycolmap 4.2.1 `TwoViewGeometryOptions()`
/// (with a fixed `ransac.random_seed` instead of COLMAP's "random"), plus gluemap's `polish`
/// (on by default; `polish: None` reproduces COLMAP's stored models).
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewGeometryOptions {
    pub min_num_inliers: usize,
    /// If > 0, pairs whose inlier ratio is below it are `DEGENERATE`.
    pub min_inlier_ratio: f64,
    pub min_e_f_inlier_ratio: f64,
    pub max_h_inlier_ratio: f64,
    pub watermark_min_inlier_ratio: f64,
    /// Width of the border band as a fraction of the image diagonal.
    pub watermark_border_size: f64,
    pub detect_watermark: bool,
    pub watermark_detection_max_error: f64,
    pub filter_stationary_matches: bool,
    pub stationary_matches_max_error: f64,
    pub force_h_use: bool,
    pub use_sampson_refinement: bool,
    /// gluemap's robust polish of the final `F` and `E` ([`polish_epipolar`]); `None` = COLMAP's
    /// behaviour exactly (the LO-RANSAC models are stored as they are).
    pub polish: Option<EpipolarPolishOptions>,
    pub compute_relative_pose: bool,
    pub ransac: RansacOptions,
}

impl Default for TwoViewGeometryOptions {
    fn default() -> Self {
        Self {
            min_num_inliers: 15,
            min_inlier_ratio: 0.0,
            min_e_f_inlier_ratio: 0.95,
            max_h_inlier_ratio: 0.8,
            watermark_min_inlier_ratio: 0.7,
            watermark_border_size: 0.1,
            detect_watermark: true,
            watermark_detection_max_error: 4.0,
            filter_stationary_matches: false,
            stationary_matches_max_error: 4.0,
            force_h_use: false,
            use_sampson_refinement: true,
            polish: Some(EpipolarPolishOptions::default()),
            compute_relative_pose: false,
            ransac: RansacOptions::default(),
        }
    }
}

impl TwoViewGeometryOptions {
    /// COLMAP's `TwoViewGeometryOptions::Check`.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("min_E_F_inlier_ratio", self.min_e_f_inlier_ratio),
            ("max_H_inlier_ratio", self.max_h_inlier_ratio),
            ("watermark_min_inlier_ratio", self.watermark_min_inlier_ratio),
            ("watermark_border_size", self.watermark_border_size),
            ("min_inlier_ratio", self.min_inlier_ratio),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("two-view geometry option {name} must be in [0, 1], got {v}"));
            }
        }
        self.ransac.validate()
    }
}

/// The verified geometry of an image pair (COLMAP's `TwoViewGeometry`), image 1 → image 2.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewGeometry {
    pub config: TwoViewGeometryConfig,
    /// Inlier matches `[idx1, idx2]` (a subset of the input matches, in input order).
    pub inlier_matches: Vec<[u32; 2]>,
    pub f: Option<Matrix3<f64>>,
    pub e: Option<Matrix3<f64>>,
    pub h: Option<Matrix3<f64>>,
    pub cam2_from_cam1: Option<Rigid3>,
    /// Median triangulation angle of the inliers under `cam2_from_cam1`, degrees.
    pub tri_angle_deg: Option<f64>,
}

impl TwoViewGeometry {
    fn with_config(config: TwoViewGeometryConfig) -> Self {
        Self {
            config,
            inlier_matches: Vec::new(),
            f: None,
            e: None,
            h: None,
            cam2_from_cam1: None,
            tri_angle_deg: None,
        }
    }
}

/// COLMAP's `Camera::CamFromImgThreshold`: a pixel threshold in normalized image units.
pub fn cam_from_img_threshold(camera: &Camera, threshold_px: f64) -> f64 {
    threshold_px / camera.mean_focal_length()
}

fn run_ransac<E, L>(options: &RansacOptions, e: E, l: L, x: &[E::X], y: &[E::Y]) -> RansacReport<E::Model>
where
    E: Estimator,
    L: Estimator<X = E::X, Y = E::Y, Model = E::Model>,
{
    Ransac::new(options.clone(), e, l).estimate(x, y)
}

/// The inlier mask and support of `model` at `max_error` over all correspondences.
fn epipolar_support(
    model: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    max_error: f64,
) -> (Support, Vec<bool>) {
    let max_residual = max_error * max_error;
    let residuals: Vec<f64> = x1.iter().zip(x2).map(|(a, b)| squared_sampson_error(model, a, b)).collect();
    (Support::evaluate(&residuals, max_residual), residuals.iter().map(|&r| r <= max_residual).collect())
}

/// Refines an epipolar model on its inliers and recomputes the inlier mask; keeps the refined
/// model unless it keeps fewer than half of the inliers.
fn sampson_refine_report(
    report: &mut RansacReport<Matrix3<f64>>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    max_error: f64,
    kind: EpipolarKind,
) {
    let Some(model) = report.model.filter(|_| report.success) else { return };
    let (in1, in2): (Vec<Vector2<f64>>, Vec<Vector2<f64>>) =
        report.inlier_mask.iter().zip(x1.iter().zip(x2)).filter(|(m, _)| **m).map(|(_, (a, b))| (*a, *b)).unzip();
    let Some(refined) = refine_sampson(&model, &in1, &in2, kind, &SampsonRefineOptions::default()) else { return };
    let (support, mask) = epipolar_support(&refined, x1, x2, max_error);
    // The refined model is kept even when it loses a few borderline inliers (pycolmap 4.2.1 does
    // the same: on real pairs its inlier counts equal our post-refinement counts, and the
    // refined E gives 5-10x smaller pose errors). Only a collapse of the support is refused.
    if 2 * support.num_inliers >= report.support.num_inliers {
        report.support = support;
        report.inlier_mask = mask;
        report.model = Some(refined);
    }
}

/// Replaces a successful epipolar model by its [`polish_epipolar`] result and recomputes the inlier
/// mask and support at `max_error`.
fn polish_report(
    report: &mut RansacReport<Matrix3<f64>>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    max_error: f64,
    kind: EpipolarKind,
    options: &EpipolarPolishOptions,
) {
    let Some(model) = report.model.filter(|_| report.success) else { return };
    let Some(polished) = polish_epipolar(&model, x1, x2, max_error, kind, options) else { return };
    (report.support, report.inlier_mask) = epipolar_support(&polished, x1, x2, max_error);
    report.model = Some(polished);
}

fn extract_inliers(matches: &[[u32; 2]], mask: &[bool]) -> Vec<[u32; 2]> {
    matches.iter().zip(mask).filter(|(_, m)| **m).map(|(m, _)| *m).collect()
}

/// COLMAP's `DetectWatermarkMatches`: the inliers are a watermark (or a time stamp, a logo...)
/// if at least `watermark_min_inlier_ratio` of them lie in the border band of **both** images
/// (outside the box inset by `watermark_border_size · diagonal`) and a pure 2D translation
/// (LO-RANSAC, `watermark_detection_max_error` px) explains at least that ratio of all inliers.
pub fn detect_watermark(
    camera1: &Camera,
    points1: &[Vector2<f64>],
    camera2: &Camera,
    points2: &[Vector2<f64>],
    inlier_mask: &[bool],
    options: &TwoViewGeometryOptions,
) -> bool {
    let inset = |c: &Camera| {
        let (w, h) = (c.width as f64, c.height as f64);
        let b = options.watermark_border_size * (w * w + h * h).sqrt();
        move |p: &Vector2<f64>| p[0] >= b && p[0] <= w - b && p[1] >= b && p[1] <= h - b
    };
    let (inside1, inside2) = (inset(camera1), inset(camera2));
    let mut in1 = Vec::new();
    let mut in2 = Vec::new();
    let mut num_in_border = 0usize;
    for ((a, b), &m) in points1.iter().zip(points2).zip(inlier_mask) {
        if m {
            in1.push(*a);
            in2.push(*b);
            if !inside1(a) && !inside2(b) {
                num_in_border += 1;
            }
        }
    }
    let num_inliers = in1.len();
    if num_inliers == 0 || (num_in_border as f64 / num_inliers as f64) < options.watermark_min_inlier_ratio {
        return false;
    }
    let mut ro = options.ransac.clone();
    ro.max_error = options.watermark_detection_max_error;
    ro.min_inlier_ratio = options.watermark_min_inlier_ratio;
    let report = run_ransac(&ro, Translation2, Translation2, &in1, &in2);
    report.support.num_inliers as f64 / num_inliers as f64 >= options.watermark_min_inlier_ratio
}

/// COLMAP's `FilterStationaryMatches`: drops matches that move by at most `max_error` pixels
/// (and matches whose indices are out of range).
pub fn filter_stationary_matches(
    max_error: f64,
    points1: &[Vector2<f64>],
    points2: &[Vector2<f64>],
    matches: &[[u32; 2]],
) -> Vec<[u32; 2]> {
    let max_sq = max_error * max_error;
    matches
        .iter()
        .copied()
        .filter(|&[i, j]| match (points1.get(i as usize), points2.get(j as usize)) {
            (Some(a), Some(b)) => (a - b).norm_squared() > max_sq,
            _ => false,
        })
        .collect()
}

/// Estimates the two-view geometry of a pair from `matches` (`[idx into points1, idx into
/// points2]`, pixel coordinates in COLMAP's convention). Matches whose index is out of range or
/// whose points are not finite are ignored (never inliers). See the module documentation for the procedure.
pub fn estimate_two_view_geometry(
    camera1: &Camera,
    points1: &[Vector2<f64>],
    camera2: &Camera,
    points2: &[Vector2<f64>],
    matches: &[[u32; 2]],
    options: &TwoViewGeometryOptions,
) -> TwoViewGeometry {
    let valid: Vec<[u32; 2]> = matches
        .iter()
        .copied()
        .filter(|&[i, j]| {
            let finite = |p: &Vector2<f64>| p[0].is_finite() && p[1].is_finite();
            points1.get(i as usize).is_some_and(finite) && points2.get(j as usize).is_some_and(finite)
        })
        .collect();
    let matches = if options.filter_stationary_matches {
        filter_stationary_matches(options.stationary_matches_max_error, points1, points2, &valid)
    } else {
        valid
    };
    let mut geometry = if options.force_h_use {
        estimate_homography_only(camera1, points1, camera2, points2, &matches, options)
    } else {
        estimate_epipolar(camera1, points1, camera2, points2, &matches, options)
    };
    let want_pose = options.compute_relative_pose || geometry.config == TwoViewGeometryConfig::Calibrated;
    if want_pose && geometry.config.is_valid() && !geometry.inlier_matches.is_empty() {
        let e = geometry.e.filter(|_| geometry.config != TwoViewGeometryConfig::Uncalibrated).or_else(|| {
            geometry
                .f
                .map(|f| essential_from_fundamental(&f, &calibration_matrix(camera1), &calibration_matrix(camera2)))
        });
        if let Some(e) = e {
            let (x1, x2) = normalized_matches(camera1, points1, camera2, points2, &geometry.inlier_matches);
            if let Some(pose) = pose_from_essential(&e, &x1, &x2) {
                geometry.cam2_from_cam1 = Some(pose.cam2_from_cam1);
                geometry.tri_angle_deg = Some(pose.tri_angle_deg);
            }
        }
    }
    geometry
}

fn matched_points(
    points1: &[Vector2<f64>],
    points2: &[Vector2<f64>],
    matches: &[[u32; 2]],
) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
    matches.iter().map(|&[i, j]| (points1[i as usize], points2[j as usize])).unzip()
}

/// COLMAP's `EstimateCalibratedHomography` (`force_H_use`).
fn estimate_homography_only(
    camera1: &Camera,
    points1: &[Vector2<f64>],
    camera2: &Camera,
    points2: &[Vector2<f64>],
    matches: &[[u32; 2]],
    options: &TwoViewGeometryOptions,
) -> TwoViewGeometry {
    if matches.len() < options.min_num_inliers {
        return TwoViewGeometry::with_config(TwoViewGeometryConfig::Degenerate);
    }
    let (p1, p2) = matched_points(points1, points2, matches);
    let h = Ransac::new(options.ransac.clone(), HomographyDlt, HomographyDlt)
        .with_support_measure(SupportMeasure::MEstimator)
        .estimate(&p1, &p2);
    let mut g = TwoViewGeometry::with_config(TwoViewGeometryConfig::Degenerate);
    g.h = h.model;
    if !h.success || h.support.num_inliers < options.min_num_inliers {
        return g;
    }
    g.config = TwoViewGeometryConfig::PlanarOrPanoramic;
    g.inlier_matches = extract_inliers(matches, &h.inlier_mask);
    if options.detect_watermark && detect_watermark(camera1, &p1, camera2, &p2, &h.inlier_mask, options) {
        g.config = TwoViewGeometryConfig::Watermark;
    }
    g
}

/// COLMAP's `EstimateCalibratedTwoViewGeometry` / `EstimateUncalibratedTwoViewGeometry`.
fn estimate_epipolar(
    camera1: &Camera,
    points1: &[Vector2<f64>],
    camera2: &Camera,
    points2: &[Vector2<f64>],
    matches: &[[u32; 2]],
    options: &TwoViewGeometryOptions,
) -> TwoViewGeometry {
    let min_inl = options.min_num_inliers;
    if matches.len() < min_inl {
        return TwoViewGeometry::with_config(TwoViewGeometryConfig::Degenerate);
    }
    let calibrated = camera1.has_prior_focal_length && camera2.has_prior_focal_length;
    let (p1, p2) = matched_points(points1, points2, matches);
    let mut ransac_options = options.ransac.clone();
    if options.min_inlier_ratio > 0.0 {
        ransac_options.min_inlier_ratio = options.min_inlier_ratio;
    }

    // E on normalized coordinates (calibrated path only). Matches whose pixels cannot be
    // unprojected take no part and are never E inliers.
    let e_report = calibrated.then(|| {
        let mut idx = Vec::with_capacity(p1.len());
        let mut n1 = Vec::with_capacity(p1.len());
        let mut n2 = Vec::with_capacity(p1.len());
        for (k, (a, b)) in p1.iter().zip(&p2).enumerate() {
            if let (Ok(x), Ok(y)) = (camera1.cam_from_img(a), camera2.cam_from_img(b)) {
                idx.push(k);
                n1.push(x);
                n2.push(y);
            }
        }
        let mut eo = ransac_options.clone();
        eo.max_error = 0.5
            * (cam_from_img_threshold(camera1, options.ransac.max_error)
                + cam_from_img_threshold(camera2, options.ransac.max_error));
        let mut r = run_ransac(&eo, EssentialFivePoint, EssentialFivePoint, &n1, &n2);
        if options.use_sampson_refinement {
            sampson_refine_report(&mut r, &n1, &n2, eo.max_error, EpipolarKind::Essential);
        }
        if let Some(polish) = &options.polish {
            polish_report(&mut r, &n1, &n2, eo.max_error, EpipolarKind::Essential, polish);
        }
        // Map the mask back to all matches.
        if r.success {
            let mut mask = vec![false; p1.len()];
            for (m, &k) in r.inlier_mask.iter().zip(&idx) {
                mask[k] = *m;
            }
            r.inlier_mask = mask;
        }
        r
    });

    // COLMAP 4.2: F and H hypotheses are ranked by MSAC (`MEstimatorSupportMeasurer`); with
    // `use_sampson_refinement` the LO step refines the best F by Sampson error
    // (`FundamentalMatrixSampsonEstimator`) and the LO-RANSAC model is stored as is.
    let mut f_report = if options.use_sampson_refinement {
        Ransac::new(ransac_options.clone(), FundamentalSevenPoint, FundamentalSampsonLocal)
            .with_support_measure(SupportMeasure::MEstimator)
            .estimate(&p1, &p2)
    } else {
        Ransac::new(ransac_options.clone(), FundamentalSevenPoint, FundamentalEightPoint)
            .with_support_measure(SupportMeasure::MEstimator)
            .estimate(&p1, &p2)
    };
    if let Some(polish) = &options.polish {
        polish_report(&mut f_report, &p1, &p2, ransac_options.max_error, EpipolarKind::Fundamental, polish);
    }
    let h_report = Ransac::new(ransac_options.clone(), HomographyDlt, HomographyDlt)
        .with_support_measure(SupportMeasure::MEstimator)
        .estimate(&p1, &p2);

    let mut g = TwoViewGeometry::with_config(TwoViewGeometryConfig::Degenerate);
    g.e = e_report.as_ref().and_then(|r| r.model);
    g.f = f_report.model;
    g.h = h_report.model;

    let (e_ok, n_e) = e_report.as_ref().map_or((false, 0), |r| (r.success, r.support.num_inliers));
    let (f_ok, n_f) = (f_report.success, f_report.support.num_inliers);
    let (h_ok, n_h) = (h_report.success, h_report.support.num_inliers);
    if (!e_ok && !f_ok && !h_ok) || (n_e < min_inl && n_f < min_inl && n_h < min_inl) {
        return g;
    }
    let ratio = |a: usize, b: usize| a as f64 / b as f64; // b = 0 → inf/NaN as in COLMAP
    let empty: Vec<bool> = Vec::new();
    let e_mask = e_report.as_ref().map_or(&empty, |r| &r.inlier_mask);

    let mut best_mask: &Vec<bool>;
    let mut num_inliers: usize;
    if e_ok && ratio(n_e, n_f) > options.min_e_f_inlier_ratio && n_e >= min_inl {
        if n_e >= n_f {
            (num_inliers, best_mask) = (n_e, e_mask);
        } else {
            (num_inliers, best_mask) = (n_f, &f_report.inlier_mask);
        }
        if ratio(n_h, n_e) > options.max_h_inlier_ratio {
            g.config = TwoViewGeometryConfig::PlanarOrPanoramic;
            if n_h > num_inliers {
                (num_inliers, best_mask) = (n_h, &h_report.inlier_mask);
            }
        } else {
            g.config = TwoViewGeometryConfig::Calibrated;
        }
    } else if f_ok && n_f >= min_inl {
        (num_inliers, best_mask) = (n_f, &f_report.inlier_mask);
        if ratio(n_h, n_f) > options.max_h_inlier_ratio {
            g.config = TwoViewGeometryConfig::PlanarOrPanoramic;
            // COLMAP's uncalibrated path prefers H on ties, the calibrated one does not.
            if n_h > num_inliers || (!calibrated && n_h == num_inliers) {
                (num_inliers, best_mask) = (n_h, &h_report.inlier_mask);
            }
        } else {
            g.config = TwoViewGeometryConfig::Uncalibrated;
        }
    } else if h_ok && n_h >= min_inl {
        (num_inliers, best_mask) = (n_h, &h_report.inlier_mask);
        g.config = TwoViewGeometryConfig::PlanarOrPanoramic;
    } else {
        return g;
    }
    g.inlier_matches = extract_inliers(matches, best_mask);
    if options.min_inlier_ratio > 0.0 && (num_inliers as f64 / matches.len() as f64) < options.min_inlier_ratio {
        g.config = TwoViewGeometryConfig::Degenerate;
        return g;
    }
    if options.detect_watermark && detect_watermark(camera1, &p1, camera2, &p2, best_mask, options) {
        g.config = TwoViewGeometryConfig::Watermark;
    }
    g
}

#[cfg(test)]
mod tests;
