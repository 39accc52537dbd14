//! Projection and unprojection for every camera model, with analytic Jacobians.
//!
//! This module implements COLMAP 4.2's camera-model math (`src/colmap/sensor/models.h` and
//! `src/colmap/sensor/models/*.h`: `ImgFromCam`, `CamFromImg`, `Distortion`,
//! `IterativeUndistortion`, `FisheyeFromNormal`, `NormalFromFisheye`) for every
//! [`CameraModelId`], with COLMAP's parameter order and COLMAP's pixel convention (see
//! [`super::camera`]: the centre of the top-left pixel is `(0.5, 0.5)`).
//!
//! # The projection pipeline
//!
//! A camera-frame point `p = (u, v, w)` maps to a pixel in four steps (COLMAP's order of
//! operations is kept, so values agree with pycolmap to the last few ulps):
//!
//! 1. **Normalization**: `(a, b) = (u / w, v / w)`.
//! 2. **Fisheye mapping** (fisheye models only, COLMAP's `FisheyeFromNormal`): with
//!    `r = √(a² + b²)` and `θ = atan(r)` (the angle between the ray and the optical axis),
//!    `(ũ, ṽ) = (a, b) · θ / r`; when `r ≤ ε` (machine epsilon) the point is left unchanged
//!    (the limit of `θ / r` is 1). Perspective models use `(ũ, ṽ) = (a, b)`.
//! 3. **Distortion** (COLMAP's `Distortion`, an additive offset):
//!    `(x_d, y_d) = (ũ + Δu, ṽ + Δv)` with `(Δu, Δv) = D(ũ, ṽ; extra params)`, see
//!    the private `distortion` function for each model's formula.
//! 4. **Affine**: `x = f_x · x_d + c_x`, `y = f_y · y_d + c_y` (`f_x = f_y = f` for the
//!    single-focal models).
//!
//! Unprojection ([`CameraModelId::cam_from_img`]) inverts step 4 in closed form, step 3 with
//! COLMAP's trust-region Newton iteration (the private `iterative_undistortion`), and step 2 with
//! COLMAP's `NormalFromFisheye`: `θ = √(ũ² + ṽ²)`, `(a, b) = (ũ, ṽ) · sin θ / (θ cos θ)`
//! (i.e. `tan θ / θ`).
//!
//! # Cheirality and the "unchecked" projection
//!
//! [`CameraModelId::img_from_cam`] rejects points with `w < ε` (at or behind the camera
//! plane), like COLMAP's `ImgFromCam` with `check_cheirality = true`, for every model, fisheye
//! included. [`CameraModelId::img_from_cam_unchecked`] is COLMAP's `check_cheirality = false`
//! (pycolmap `Camera.img_from_cam(..., check_cheirality=False)`): it only rejects `|w| < ε`
//! and otherwise runs the same pipeline on the signed ratios `(u / w, v / w)`. Since those
//! ratios are invariant under `p → −p`, a point behind the camera lands exactly where its
//! mirror image `−p` (in front of the camera) lands — for perspective *and* fisheye models.
//! This is the "naive signed-z perspective division" used by GLUEMAP's virtual tracks and
//! by its `ReprojErrorCostWithNegativeDepth` (which negates the point before projecting).
//!
//! # Jacobians
//!
//! [`CameraModelId::img_from_cam_with_jacobians`] returns `∂(x, y)/∂p` (2×3) and
//! `∂(x, y)/∂params` as a fixed-size [`ParamJacobian`] (2×[`MAX_NUM_PARAMS`], columns in
//! COLMAP's parameter order, the first `num_params()` used, the rest exactly zero). Both
//! are computed analytically by the chain rule through the four steps above, on the stack,
//! without allocation.
//!
//! # Unprojection accuracy
//!
//! The Newton iteration is COLMAP's, constants and all, so results agree with pycolmap 4.2.1
//! to ~1e-12 (`tests/tests/camera_models_pycolmap.rs`). Its stopping rule (a step shorter
//! than 1e-5, after which the step is applied) leaves an error of order 1e-11 in the
//! undistorted coordinates for realistic lenses. For fisheye models that is an error in the
//! angle θ; the normalized coordinates `tan θ` amplify it by `1 + tan² θ`, i.e. to ~1e-9 at
//! 80° off the axis. Callers needing rays far off a fisheye's axis should work with
//! [`CameraModelId::cam_ray_from_img`]'s bearing (whose error is the angular one).
//!
//! # Deliberate strictness beyond COLMAP
//!
//! * Projection returns `None` (instead of COLMAP's NaN/inf pixels) when the input point or
//!   the result is not finite, and when the parameter slice has the wrong length.
//! * Unprojection returns an [`UndistortError`] where COLMAP returns `nullopt` (Newton did not
//!   converge) and also where COLMAP would return a meaningless value: non-finite input or
//!   output, and fisheye pixels whose undistorted angle is at or beyond 90°, for which COLMAP's
//!   `NormalFromFisheye` silently skips the `tan θ / θ` scaling and returns the fisheye
//!   coordinates unchanged (a ray with `θ ≥ 90°` has no `(x, y, 1)` form).

use nalgebra::{Matrix2, Matrix2x3, SMatrix, Vector2, Vector3};

use super::camera::Camera;
use super::camera_model::CameraModelId;
use super::rigid3::Rigid3;

/// The largest number of parameters of any supported model (FULL_OPENCV, THIN_PRISM_FISHEYE).
pub const MAX_NUM_PARAMS: usize = 12;

/// `∂(x, y)/∂params`: row 0 is `∂x`, row 1 is `∂y`; column `j` is parameter `j` in COLMAP's
/// order. Only the first [`CameraModelId::num_params`] columns are meaningful; the others are
/// zero. Use `jac.columns(0, model.num_params())` (or `fixed_columns::<N>(0)`) to view them.
pub type ParamJacobian = SMatrix<f64, 2, MAX_NUM_PARAMS>;

/// COLMAP's `std::numeric_limits<double>::epsilon()` guards.
const EPS: f64 = f64::EPSILON;

/// COLMAP's `IterativeUndistortion` constants (its trust-region Newton variant; pycolmap
/// 4.2.1 agrees with this implementation to ~1e-12, and fails on the same pixels).
const UNDISTORT_MAX_ITERATIONS: usize = 100;
/// Convergence when the squared norm of the Newton step is below this (step < 1e-5).
const UNDISTORT_MIN_STEP_SQUARED_NORM: f64 = 1e-10;
/// Trust region: `‖step‖ ≤ max(‖x‖ · 0.1, 0.1)`.
const UNDISTORT_REL_STEP_RADIUS: f64 = 0.1;
const UNDISTORT_STEP_RADIUS: f64 = 0.1;

/// Why a pixel could not be lifted to normalized camera coordinates.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum UndistortError {
    #[error("cannot unproject pixel ({x}, {y}) with camera model {model}: the pixel coordinates are not finite")]
    NonFiniteInput { model: CameraModelId, x: f64, y: f64 },
    #[error("cannot unproject pixel ({x}, {y}) with camera model {model}: {got} parameters given, the model needs {expected}")]
    WrongParamCount { model: CameraModelId, x: f64, y: f64, got: usize, expected: usize },
    #[error(
        "cannot unproject pixel ({x}, {y}) with camera model {model}: the iterative undistortion did not converge \
         within {iterations} Newton iterations (last step norm {last_step_norm:e}); the pixel is probably outside \
         the region where the distortion is invertible"
    )]
    NotConverged { model: CameraModelId, x: f64, y: f64, iterations: usize, last_step_norm: f64 },
    #[error(
        "cannot unproject pixel ({x}, {y}) with fisheye camera model {model}: its ray makes an angle of {theta} rad \
         (≥ 90°) with the optical axis, which has no normalized (x, y, 1) form"
    )]
    BeyondFisheyeHemisphere { model: CameraModelId, x: f64, y: f64, theta: f64 },
    #[error("cannot unproject pixel ({x}, {y}) with camera model {model}: the result is not finite (degenerate parameters?)")]
    NonFiniteResult { model: CameraModelId, x: f64, y: f64 },
}

/// Focal lengths, principal point and distortion parameters of a parameter slice.
struct Intrinsics<'a> {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    /// The extra (distortion) parameters, in COLMAP's order.
    extra: &'a [f64],
    /// Whether the model has a single focal length (column 0 is `f`, columns 1, 2 are `cx, cy`).
    single_focal: bool,
}

impl<'a> Intrinsics<'a> {
    #[inline(always)]
    fn split(model: CameraModelId, params: &'a [f64]) -> Option<Self> {
        if params.len() != model.num_params() {
            return None;
        }
        Some(match model {
            CameraModelId::SimplePinhole
            | CameraModelId::SimpleRadial
            | CameraModelId::Radial
            | CameraModelId::SimpleRadialFisheye
            | CameraModelId::RadialFisheye => Intrinsics {
                fx: params[0],
                fy: params[0],
                cx: params[1],
                cy: params[2],
                extra: &params[3..],
                single_focal: true,
            },
            CameraModelId::Pinhole
            | CameraModelId::OpenCv
            | CameraModelId::OpenCvFisheye
            | CameraModelId::FullOpenCv
            | CameraModelId::ThinPrismFisheye => Intrinsics {
                fx: params[0],
                fy: params[1],
                cx: params[2],
                cy: params[3],
                extra: &params[4..],
                single_focal: false,
            },
        })
    }

    /// Index of the first extra parameter in the full parameter vector.
    #[inline(always)]
    fn extra_offset(&self) -> usize {
        if self.single_focal {
            3
        } else {
            4
        }
    }
}

/// The additive distortion `(Δu, Δv) = D(u, v)` of a model (COLMAP's `Distortion`), with,
/// on request, its 2×2 Jacobian `∂(Δu, Δv)/∂(u, v)` and its Jacobian with respect to the
/// extra parameters (`jac_extra[row][k]` = `∂Δ_row/∂extra_k`).
///
/// With `r² = u² + v²` (for the fisheye models `r` is the angle θ):
///
/// * SIMPLE_PINHOLE, PINHOLE: `Δ = 0`.
/// * SIMPLE_RADIAL (`k`), SIMPLE_RADIAL_FISHEYE (`k`): `Δ = (u, v) · k r²`.
/// * RADIAL (`k1, k2`), RADIAL_FISHEYE (`k1, k2`): `Δ = (u, v) · (k1 r² + k2 r⁴)`.
/// * OPENCV (`k1, k2, p1, p2`): `ρ = k1 r² + k2 r⁴`,
///   `Δu = u ρ + 2 p1 u v + p2 (r² + 2u²)`, `Δv = v ρ + 2 p2 u v + p1 (r² + 2v²)`.
/// * OPENCV_FISHEYE (`k1..k4`): `Δ = (u, v) · (k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`.
/// * FULL_OPENCV (`k1, k2, p1, p2, k3, k4, k5, k6`):
///   `ρ = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)`,
///   `Δu = u ρ + 2 p1 u v + p2 (r² + 2u²) − u`, `Δv = v ρ + 2 p2 u v + p1 (r² + 2v²) − v`.
/// * THIN_PRISM_FISHEYE (`k1, k2, p1, p2, k3, k4, sx1, sy1`):
///   `ρ = k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸`,
///   `Δu = u ρ + 2 p1 u v + p2 (θ² + 2u²) + sx1 θ²`, `Δv = v ρ + 2 p2 u v + p1 (θ² + 2v²) + sy1 θ²`.
///
/// `extra` must hold the model's extra parameters (checked by the callers).
#[inline(always)]
fn distortion(
    model: CameraModelId,
    extra: &[f64],
    u: f64,
    v: f64,
    jac_uv: Option<&mut Matrix2<f64>>,
    jac_extra: Option<&mut [[f64; 8]; 2]>,
) -> (f64, f64) {
    match model {
        CameraModelId::SimplePinhole | CameraModelId::Pinhole => {
            if let Some(j) = jac_uv {
                *j = Matrix2::zeros();
            }
            (0.0, 0.0)
        }
        CameraModelId::SimpleRadial | CameraModelId::SimpleRadialFisheye => {
            let k = extra[0];
            let u2 = u * u;
            let v2 = v * v;
            let r2 = u2 + v2;
            let radial = k * r2;
            if let Some(j) = jac_uv {
                // ∂ρ/∂u = 2 k u.
                let two_k = 2.0 * k;
                *j = Matrix2::new(radial + two_k * u2, two_k * u * v, two_k * u * v, radial + two_k * v2);
            }
            if let Some(je) = jac_extra {
                je[0][0] = u * r2;
                je[1][0] = v * r2;
            }
            (u * radial, v * radial)
        }
        CameraModelId::Radial | CameraModelId::RadialFisheye => {
            let (k1, k2) = (extra[0], extra[1]);
            let u2 = u * u;
            let v2 = v * v;
            let r2 = u2 + v2;
            let r4 = r2 * r2;
            let radial = k1 * r2 + k2 * r4;
            if let Some(j) = jac_uv {
                // ∂ρ/∂u = 2u (k1 + 2 k2 r²).
                let dr = 2.0 * (k1 + 2.0 * k2 * r2);
                *j = Matrix2::new(radial + dr * u2, dr * u * v, dr * u * v, radial + dr * v2);
            }
            if let Some(je) = jac_extra {
                je[0][0] = u * r2;
                je[1][0] = v * r2;
                je[0][1] = u * r4;
                je[1][1] = v * r4;
            }
            (u * radial, v * radial)
        }
        CameraModelId::OpenCv => {
            let (k1, k2, p1, p2) = (extra[0], extra[1], extra[2], extra[3]);
            let u2 = u * u;
            let uv = u * v;
            let v2 = v * v;
            let r2 = u2 + v2;
            let r4 = r2 * r2;
            let radial = k1 * r2 + k2 * r4;
            let du = u * radial + 2.0 * p1 * uv + p2 * (r2 + 2.0 * u2);
            let dv = v * radial + 2.0 * p2 * uv + p1 * (r2 + 2.0 * v2);
            if let Some(j) = jac_uv {
                let dr = 2.0 * (k1 + 2.0 * k2 * r2);
                *j = Matrix2::new(
                    radial + dr * u2 + 2.0 * p1 * v + 6.0 * p2 * u,
                    dr * uv + 2.0 * p1 * u + 2.0 * p2 * v,
                    dr * uv + 2.0 * p2 * v + 2.0 * p1 * u,
                    radial + dr * v2 + 2.0 * p2 * u + 6.0 * p1 * v,
                );
            }
            if let Some(je) = jac_extra {
                je[0][0] = u * r2;
                je[1][0] = v * r2;
                je[0][1] = u * r4;
                je[1][1] = v * r4;
                je[0][2] = 2.0 * uv;
                je[1][2] = r2 + 2.0 * v2;
                je[0][3] = r2 + 2.0 * u2;
                je[1][3] = 2.0 * uv;
            }
            (du, dv)
        }
        CameraModelId::OpenCvFisheye => {
            let (k1, k2, k3, k4) = (extra[0], extra[1], extra[2], extra[3]);
            let theta2 = u * u + v * v;
            let theta4 = theta2 * theta2;
            let theta6 = theta4 * theta2;
            let theta8 = theta4 * theta4;
            let radial = k1 * theta2 + k2 * theta4 + k3 * theta6 + k4 * theta8;
            if let Some(j) = jac_uv {
                // ∂ρ/∂u = 2u (k1 + 2 k2 θ² + 3 k3 θ⁴ + 4 k4 θ⁶).
                let dr = 2.0 * (k1 + 2.0 * k2 * theta2 + 3.0 * k3 * theta4 + 4.0 * k4 * theta6);
                *j = Matrix2::new(radial + dr * u * u, dr * u * v, dr * u * v, radial + dr * v * v);
            }
            if let Some(je) = jac_extra {
                je[0][0] = u * theta2;
                je[1][0] = v * theta2;
                je[0][1] = u * theta4;
                je[1][1] = v * theta4;
                je[0][2] = u * theta6;
                je[1][2] = v * theta6;
                je[0][3] = u * theta8;
                je[1][3] = v * theta8;
            }
            (u * radial, v * radial)
        }
        CameraModelId::FullOpenCv => {
            let (k1, k2, p1, p2) = (extra[0], extra[1], extra[2], extra[3]);
            let (k3, k4, k5, k6) = (extra[4], extra[5], extra[6], extra[7]);
            let u2 = u * u;
            let uv = u * v;
            let v2 = v * v;
            let r2 = u2 + v2;
            let r4 = r2 * r2;
            let r6 = r4 * r2;
            let num = 1.0 + k1 * r2 + k2 * r4 + k3 * r6;
            let den = 1.0 + k4 * r2 + k5 * r4 + k6 * r6;
            let radial = num / den;
            let du = u * radial + 2.0 * p1 * uv + p2 * (r2 + 2.0 * u2) - u;
            let dv = v * radial + 2.0 * p2 * uv + p1 * (r2 + 2.0 * v2) - v;
            if let Some(j) = jac_uv {
                // ∂ρ/∂(r²) = (N' D − N D') / D², ∂ρ/∂u = 2u ∂ρ/∂(r²).
                let dnum = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4;
                let dden = k4 + 2.0 * k5 * r2 + 3.0 * k6 * r4;
                let dr = 2.0 * (dnum * den - num * dden) / (den * den);
                *j = Matrix2::new(
                    radial - 1.0 + dr * u2 + 2.0 * p1 * v + 6.0 * p2 * u,
                    dr * uv + 2.0 * p1 * u + 2.0 * p2 * v,
                    dr * uv + 2.0 * p2 * v + 2.0 * p1 * u,
                    radial - 1.0 + dr * v2 + 2.0 * p2 * u + 6.0 * p1 * v,
                );
            }
            if let Some(je) = jac_extra {
                let inv_den = 1.0 / den;
                let radial_over_den = radial * inv_den;
                // ∂ρ/∂k1 = r²/D, ∂ρ/∂k2 = r⁴/D, ∂ρ/∂k3 = r⁶/D,
                // ∂ρ/∂k4 = −ρ r²/D, ∂ρ/∂k5 = −ρ r⁴/D, ∂ρ/∂k6 = −ρ r⁶/D.
                let cols: [(usize, f64); 6] = [
                    (0, r2 * inv_den),
                    (1, r4 * inv_den),
                    (4, r6 * inv_den),
                    (5, -r2 * radial_over_den),
                    (6, -r4 * radial_over_den),
                    (7, -r6 * radial_over_den),
                ];
                for (c, d_radial) in cols {
                    je[0][c] = u * d_radial;
                    je[1][c] = v * d_radial;
                }
                je[0][2] = 2.0 * uv;
                je[1][2] = r2 + 2.0 * v2;
                je[0][3] = r2 + 2.0 * u2;
                je[1][3] = 2.0 * uv;
            }
            (du, dv)
        }
        CameraModelId::ThinPrismFisheye => {
            let (k1, k2, p1, p2) = (extra[0], extra[1], extra[2], extra[3]);
            let (k3, k4, sx1, sy1) = (extra[4], extra[5], extra[6], extra[7]);
            let u2 = u * u;
            let uv = u * v;
            let v2 = v * v;
            let r2 = u2 + v2;
            let r4 = r2 * r2;
            let r6 = r4 * r2;
            let r8 = r6 * r2;
            let radial = k1 * r2 + k2 * r4 + k3 * r6 + k4 * r8;
            let du = u * radial + 2.0 * p1 * uv + p2 * (r2 + 2.0 * u2) + sx1 * r2;
            let dv = v * radial + 2.0 * p2 * uv + p1 * (r2 + 2.0 * v2) + sy1 * r2;
            if let Some(j) = jac_uv {
                let dr = 2.0 * (k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4 + 4.0 * k4 * r6);
                *j = Matrix2::new(
                    radial + dr * u2 + 2.0 * p1 * v + 6.0 * p2 * u + 2.0 * sx1 * u,
                    dr * uv + 2.0 * p1 * u + 2.0 * p2 * v + 2.0 * sx1 * v,
                    dr * uv + 2.0 * p2 * v + 2.0 * p1 * u + 2.0 * sy1 * u,
                    radial + dr * v2 + 2.0 * p2 * u + 6.0 * p1 * v + 2.0 * sy1 * v,
                );
            }
            if let Some(je) = jac_extra {
                je[0][0] = u * r2;
                je[1][0] = v * r2;
                je[0][1] = u * r4;
                je[1][1] = v * r4;
                je[0][2] = 2.0 * uv;
                je[1][2] = r2 + 2.0 * v2;
                je[0][3] = r2 + 2.0 * u2;
                je[1][3] = 2.0 * uv;
                je[0][4] = u * r6;
                je[1][4] = v * r6;
                je[0][5] = u * r8;
                je[1][5] = v * r8;
                je[0][6] = r2;
                je[1][6] = 0.0;
                je[0][7] = 0.0;
                je[1][7] = r2;
            }
            (du, dv)
        }
    }
}

/// COLMAP's `FisheyeFromNormal`: `(ũ, ṽ) = (a, b) · atan(r) / r` with `r = √(a² + b²)`,
/// identity when `r ≤ ε`. With `jac`, also writes `∂(ũ, ṽ)/∂(a, b)`.
#[inline(always)]
fn fisheye_from_normal(a: f64, b: f64, jac: Option<&mut Matrix2<f64>>) -> (f64, f64) {
    let r = (a * a + b * b).sqrt();
    if r > EPS {
        let theta = r.atan();
        let s = theta / r;
        if let Some(j) = jac {
            let g = fisheye_scale_derivative_over_r(r, s);
            *j = Matrix2::new(s + a * a * g, a * b * g, a * b * g, s + b * b * g);
        }
        (a * s, b * s)
    } else {
        if let Some(j) = jac {
            *j = Matrix2::identity();
        }
        (a, b)
    }
}

/// For `s(r) = atan(r) / r`: `g = s'(r) / r = (1 / (1 + r²) − s) / r²`, so that
/// `∂(a s)/∂a = s + a² g` and `∂(a s)/∂b = a b g`. Below `r = 1e-3` the closed form cancels
/// catastrophically and the Taylor series `−2/3 + 4r²/5 − 6r⁴/7` (error `O(r⁶)`) is used.
#[inline(always)]
fn fisheye_scale_derivative_over_r(r: f64, s: f64) -> f64 {
    let r2 = r * r;
    if r < 1e-3 {
        -2.0 / 3.0 + r2 * (4.0 / 5.0 - r2 * (6.0 / 7.0))
    } else {
        (1.0 / (1.0 + r2) - s) / r2
    }
}

/// Solves the 2×2 system `J s = rhs` by LU with partial pivoting (Eigen's `partialPivLu`).
#[inline(always)]
fn solve2_partial_piv(j: &Matrix2<f64>, rhs: &Vector2<f64>) -> Vector2<f64> {
    let (a, b, c, d, r0, r1) = if j[(1, 0)].abs() > j[(0, 0)].abs() {
        (j[(1, 0)], j[(1, 1)], j[(0, 0)], j[(0, 1)], rhs[1], rhs[0])
    } else {
        (j[(0, 0)], j[(0, 1)], j[(1, 0)], j[(1, 1)], rhs[0], rhs[1])
    };
    let l = c / a;
    let u11 = d - l * b;
    let y1 = r1 - l * r0;
    let s1 = y1 / u11;
    let s0 = (r0 - b * s1) / a;
    Vector2::new(s0, s1)
}

/// Outcome of `iterative_undistortion` when it does not converge.
struct NotConverged {
    iterations: usize,
    last_step_norm: f64,
}

/// COLMAP's `BasePerspectiveCameraModel::IterativeUndistortion`: finds `x` with
/// `x + D(x) = x₀` by Newton's method on `F(x) = x + D(x) − x₀`, starting at `x₀`.
///
/// Policy (COLMAP's constants, unchanged): at most 100 iterations; each step
/// `s = (I + ∂D/∂x)⁻¹ F(x)` is shrunk to the trust radius `max(0.1 ‖x‖, 0.1)`; the iteration
/// stops successfully right after a step with `‖s‖² < 1e-10` (that step is applied). Thanks
/// to quadratic convergence the remaining error is then `O(‖s‖²)`, typically far below
/// 1e-10 in normalized units. COLMAP computes `∂D/∂x` with `ceres::Jet`; this uses the
/// analytic derivative of `distortion`, which is the same value. A non-finite step
/// (singular Jacobian, overflow) ends the iteration early as a failure, which is what
/// COLMAP's loop ends in as well (a NaN step never passes the convergence test).
#[inline]
fn iterative_undistortion(model: CameraModelId, extra: &[f64], x0: Vector2<f64>) -> Result<Vector2<f64>, NotConverged> {
    let mut x = x0;
    let mut jd = Matrix2::zeros();
    let mut last_step_norm_sqr = f64::NAN;
    for i in 0..UNDISTORT_MAX_ITERATIONS {
        let (du, dv) = distortion(model, extra, x[0], x[1], Some(&mut jd), None);
        let j = Matrix2::new(jd[(0, 0)] + 1.0, jd[(0, 1)], jd[(1, 0)], jd[(1, 1)] + 1.0);
        let residual = Vector2::new(x[0] + du - x0[0], x[1] + dv - x0[1]);
        let mut step = solve2_partial_piv(&j, &residual);
        let radius_sqr = (x.norm_squared() * UNDISTORT_REL_STEP_RADIUS * UNDISTORT_REL_STEP_RADIUS)
            .max(UNDISTORT_STEP_RADIUS * UNDISTORT_STEP_RADIUS);
        let step_norm_sqr = step.norm_squared();
        if !step_norm_sqr.is_finite() {
            return Err(NotConverged { iterations: i + 1, last_step_norm: step_norm_sqr.sqrt() });
        }
        if step_norm_sqr > radius_sqr {
            step *= (radius_sqr / step_norm_sqr).sqrt();
        }
        x -= step;
        last_step_norm_sqr = step.norm_squared();
        if last_step_norm_sqr < UNDISTORT_MIN_STEP_SQUARED_NORM {
            return Ok(x);
        }
    }
    Err(NotConverged { iterations: UNDISTORT_MAX_ITERATIONS, last_step_norm: last_step_norm_sqr.sqrt() })
}

/// Whether the model has no distortion parameters (closed-form unprojection).
#[inline(always)]
fn is_undistorted_model(model: CameraModelId) -> bool {
    matches!(model, CameraModelId::SimplePinhole | CameraModelId::Pinhole)
}

/// The shared projection kernel. `CHECK` selects COLMAP's cheirality test (`w ≥ ε`) or only
/// `|w| ≥ ε`; `JAC` whether the Jacobians are computed.
#[inline(always)]
fn project<const CHECK: bool, const JAC: bool>(
    model: CameraModelId,
    params: &[f64],
    p: &Vector3<f64>,
    d_point: &mut Matrix2x3<f64>,
    d_params: &mut ParamJacobian,
) -> Option<Vector2<f64>> {
    let k = Intrinsics::split(model, params)?;
    let (u, v, w) = (p[0], p[1], p[2]);
    let depth_ok = if CHECK { w >= EPS } else { w.abs() >= EPS };
    if !depth_ok {
        return None;
    }

    // Step 1: normalization.
    let a = u / w;
    let b = v / w;

    // Step 2: fisheye mapping.
    let mut j_fish = Matrix2::identity();
    let (uu, vv) =
        if model.is_fisheye() { fisheye_from_normal(a, b, if JAC { Some(&mut j_fish) } else { None }) } else { (a, b) };

    // Step 3: distortion.
    let mut j_dist = Matrix2::zeros();
    let mut j_extra = [[0.0f64; 8]; 2];
    let (du, dv) = distortion(
        model,
        k.extra,
        uu,
        vv,
        if JAC { Some(&mut j_dist) } else { None },
        if JAC { Some(&mut j_extra) } else { None },
    );
    let xd = uu + du;
    let yd = vv + dv;

    // Step 4: affine.
    let x = k.fx * xd + k.cx;
    let y = k.fy * yd + k.cy;
    if !(x.is_finite() && y.is_finite()) {
        return None;
    }

    if JAC {
        // ∂(a, b)/∂(u, v, w).
        let inv_w = 1.0 / w;
        let j_norm = Matrix2x3::new(inv_w, 0.0, -a * inv_w, 0.0, inv_w, -b * inv_w);
        // ∂(x_d, y_d)/∂(a, b) = (I + J_D) J_fisheye.
        let j_d = Matrix2::new(j_dist[(0, 0)] + 1.0, j_dist[(0, 1)], j_dist[(1, 0)], j_dist[(1, 1)] + 1.0) * j_fish;
        let j_ab = j_d * j_norm;
        *d_point = Matrix2x3::new(
            k.fx * j_ab[(0, 0)],
            k.fx * j_ab[(0, 1)],
            k.fx * j_ab[(0, 2)],
            k.fy * j_ab[(1, 0)],
            k.fy * j_ab[(1, 1)],
            k.fy * j_ab[(1, 2)],
        );

        *d_params = ParamJacobian::zeros();
        if k.single_focal {
            d_params[(0, 0)] = xd;
            d_params[(1, 0)] = yd;
            d_params[(0, 1)] = 1.0;
            d_params[(1, 2)] = 1.0;
        } else {
            d_params[(0, 0)] = xd;
            d_params[(1, 1)] = yd;
            d_params[(0, 2)] = 1.0;
            d_params[(1, 3)] = 1.0;
        }
        let off = k.extra_offset();
        for e in 0..k.extra.len() {
            d_params[(0, off + e)] = k.fx * j_extra[0][e];
            d_params[(1, off + e)] = k.fy * j_extra[1][e];
        }
    }
    Some(Vector2::new(x, y))
}

impl CameraModelId {
    /// Projects a camera-frame point to a pixel: COLMAP's `ImgFromCam` (with cheirality check).
    ///
    /// Returns `None` where COLMAP returns `nullopt` — `w < ε` (the point is at or behind the
    /// camera plane), for every model, fisheye included — and additionally when the point or
    /// the projection is not finite or `params.len() != self.num_params()`.
    /// See the [module docs](self) for the formulas.
    #[inline]
    pub fn img_from_cam(&self, params: &[f64], p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        project::<true, false>(*self, params, p_cam, &mut Matrix2x3::zeros(), &mut ParamJacobian::zeros())
    }

    /// Projects a point regardless of the sign of its depth: COLMAP's `ImgFromCam` with
    /// `check_cheirality = false` (pycolmap `img_from_cam(..., check_cheirality=False)`).
    ///
    /// The pipeline runs on the signed ratios `(u / w, v / w)`, so a point behind the camera
    /// (`w < 0`) projects exactly like its mirror image `−p`: for perspective models this is
    /// `x = f_x · distort(u/w, v/w) + c_x`; for fisheye models the angle is that of `−p`,
    /// `θ = atan(√(u² + v²) / |w|)`, and the direction in the image is that of `(u/w, v/w)`.
    /// Returns `None` only when `|w| < ε` (on the camera plane, where the division diverges),
    /// when the input or result is not finite, or when `params` has the wrong length.
    #[inline]
    pub fn img_from_cam_unchecked(&self, params: &[f64], p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        project::<false, false>(*self, params, p_cam, &mut Matrix2x3::zeros(), &mut ParamJacobian::zeros())
    }

    /// [`img_from_cam`](Self::img_from_cam) with analytic Jacobians:
    /// `(pixel, ∂pixel/∂p_cam (2×3), ∂pixel/∂params)`. The parameter Jacobian is a fixed
    /// 2×[`MAX_NUM_PARAMS`] matrix whose first `num_params()` columns are the parameters in
    /// COLMAP's order and whose remaining columns are zero. Nothing is allocated.
    #[inline]
    pub fn img_from_cam_with_jacobians(
        &self,
        params: &[f64],
        p_cam: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>, ParamJacobian)> {
        let mut d_point = Matrix2x3::zeros();
        let mut d_params = ParamJacobian::zeros();
        let xy = project::<true, true>(*self, params, p_cam, &mut d_point, &mut d_params)?;
        Some((xy, d_point, d_params))
    }

    /// [`img_from_cam_unchecked`](Self::img_from_cam_unchecked) with analytic Jacobians (same
    /// layout as [`img_from_cam_with_jacobians`](Self::img_from_cam_with_jacobians)). For
    /// `w < 0` the Jacobian is that of the signed-ratio projection, i.e.
    /// `∂/∂p [project(−p)] = −J(−p)`.
    #[inline]
    pub fn img_from_cam_unchecked_with_jacobians(
        &self,
        params: &[f64],
        p_cam: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>, ParamJacobian)> {
        let mut d_point = Matrix2x3::zeros();
        let mut d_params = ParamJacobian::zeros();
        let xy = project::<false, true>(*self, params, p_cam, &mut d_point, &mut d_params)?;
        Some((xy, d_point, d_params))
    }

    /// Lifts a pixel to normalized camera coordinates `(x, y)` (the ray is `(x, y, 1)`):
    /// COLMAP's `CamFromImg`.
    ///
    /// The affine step is inverted in closed form; the distortion with COLMAP's trust-region
    /// Newton iteration (at most 100 iterations, step clamped to `max(0.1‖x‖, 0.1)`,
    /// converged once a step is shorter than 1e-5 in normalized units — see
    /// the module docs); for fisheye models the angle `θ` then becomes
    /// `tan θ / θ`-scaled normalized coordinates.
    ///
    /// Errors (never a silent NaN or garbage value):
    /// * [`UndistortError::NonFiniteInput`] for a NaN/inf pixel;
    /// * [`UndistortError::WrongParamCount`] when `params.len() != self.num_params()`;
    /// * [`UndistortError::NotConverged`] where COLMAP returns `nullopt` (typically a pixel
    ///   outside the region where the distortion is invertible, e.g. beyond the fold of a
    ///   strong barrel distortion);
    /// * [`UndistortError::BeyondFisheyeHemisphere`] for a fisheye pixel whose ray is at
    ///   90° or more from the optical axis (`θ cos θ ≤ ε` with `θ ≥ 1`), where COLMAP returns
    ///   the unscaled fisheye coordinates instead;
    /// * [`UndistortError::NonFiniteResult`] if the result overflows or the parameters are
    ///   degenerate (e.g. zero focal length).
    pub fn cam_from_img(&self, params: &[f64], xy: &Vector2<f64>) -> Result<Vector2<f64>, UndistortError> {
        let model = *self;
        let (x, y) = (xy[0], xy[1]);
        if !(x.is_finite() && y.is_finite()) {
            return Err(UndistortError::NonFiniteInput { model, x, y });
        }
        let k = Intrinsics::split(model, params).ok_or(UndistortError::WrongParamCount {
            model,
            x,
            y,
            got: params.len(),
            expected: model.num_params(),
        })?;
        let x0 = Vector2::new((x - k.cx) / k.fx, (y - k.cy) / k.fy);
        if !(x0[0].is_finite() && x0[1].is_finite()) {
            return Err(UndistortError::NonFiniteResult { model, x, y });
        }
        let undistorted = if is_undistorted_model(model) {
            x0
        } else {
            iterative_undistortion(model, k.extra, x0).map_err(|e| UndistortError::NotConverged {
                model,
                x,
                y,
                iterations: e.iterations,
                last_step_norm: e.last_step_norm,
            })?
        };
        let out = if model.is_fisheye() {
            // COLMAP's NormalFromFisheye.
            let (uu, vv) = (undistorted[0], undistorted[1]);
            let theta = (uu * uu + vv * vv).sqrt();
            let theta_cos_theta = theta * theta.cos();
            if theta_cos_theta > EPS {
                let scale = theta.sin() / theta_cos_theta;
                Vector2::new(uu * scale, vv * scale)
            } else if theta < 1.0 {
                // θ ≤ ~ε: the scale tends to 1 (COLMAP leaves the point unchanged).
                undistorted
            } else {
                return Err(UndistortError::BeyondFisheyeHemisphere { model, x, y, theta });
            }
        } else {
            undistorted
        };
        if !(out[0].is_finite() && out[1].is_finite()) {
            return Err(UndistortError::NonFiniteResult { model, x, y });
        }
        Ok(out)
    }

    /// The unit bearing of a pixel, `(x, y, 1) / ‖(x, y, 1)‖` from
    /// [`cam_from_img`](Self::cam_from_img) (COLMAP's default `CamRayFromImg`; always `z > 0`).
    pub fn cam_ray_from_img(&self, params: &[f64], xy: &Vector2<f64>) -> Result<Vector3<f64>, UndistortError> {
        let n = self.cam_from_img(params, xy)?;
        Ok(Vector3::new(n[0], n[1], 1.0).normalize())
    }
}

/// Thin wrappers over the [`CameraModelId`] methods with this camera's model and parameters.
impl Camera {
    /// See [`CameraModelId::img_from_cam`].
    #[inline]
    pub fn img_from_cam(&self, p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.model.img_from_cam(&self.params, p_cam)
    }

    /// See [`CameraModelId::img_from_cam_unchecked`].
    #[inline]
    pub fn img_from_cam_unchecked(&self, p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.model.img_from_cam_unchecked(&self.params, p_cam)
    }

    /// See [`CameraModelId::img_from_cam_with_jacobians`].
    #[inline]
    pub fn img_from_cam_with_jacobians(
        &self,
        p_cam: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>, ParamJacobian)> {
        self.model.img_from_cam_with_jacobians(&self.params, p_cam)
    }

    /// See [`CameraModelId::cam_from_img`].
    #[inline]
    pub fn cam_from_img(&self, xy: &Vector2<f64>) -> Result<Vector2<f64>, UndistortError> {
        self.model.cam_from_img(&self.params, xy)
    }

    /// See [`CameraModelId::cam_ray_from_img`].
    #[inline]
    pub fn cam_ray_from_img(&self, xy: &Vector2<f64>) -> Result<Vector3<f64>, UndistortError> {
        self.model.cam_ray_from_img(&self.params, xy)
    }

    /// Projects a world point through the pose `cam_from_world` (COLMAP's
    /// `Camera::ImgFromCam(cam_from_world * x)` with cheirality check).
    #[inline]
    pub fn img_from_world(&self, cam_from_world: &Rigid3, x_world: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.img_from_cam(&cam_from_world.transform_point(x_world))
    }
}

#[cfg(test)]
#[path = "projection_tests.rs"]
mod tests;
