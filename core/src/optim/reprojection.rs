//! Reprojection-error residuals for bundle adjustment, with analytic Jacobians, for every
//! camera model of [`crate::scene::projection`].
//!
//! Parameter blocks, in order: the 3D point `X` (`Euclidean(3)`), the frame pose
//! `rig_from_world` (`Pose`), for a non-reference sensor of a rig its `sensor_from_rig`
//! (`Pose`), and the camera parameters (`Euclidean(k)`, COLMAP's order). With
//! `X_r = R_r X + t_r` and `p = R_s X_r + t_s` (`p = X_r` for a reference sensor), the residual
//! is `r = π(p; params) − x_obs` (2 values, pixels), COLMAP's `ReprojErrorCostFunctor`.
//!
//! Jacobians (tangent spaces as in [`crate::optim::manifold`], `A = J_π R_s`):
//! `∂r/∂X = A R_r`, `∂r/∂ω_r = A (−[R_r X]×)`, `∂r/∂t_r = A`, `∂r/∂ω_s = J_π (−[R_s X_r]×)`,
//! `∂r/∂t_s = J_π`, `∂r/∂params = ∂π/∂params`.
//!
//! * [`ObservationKind::Standard`] uses the cheirality-checked projection; where it fails
//!   (`p_z < ε`, the point at or behind the camera) the residual and its Jacobians are zero —
//!   COLMAP's convention, so such an observation neither pulls nor blocks.
//! * [`ObservationKind::Virtual`] (GLUEMAP's virtual tracks) uses the *unchecked* projection
//!   ([`CameraModelId::img_from_cam_unchecked_with_jacobians`]): a point behind the camera
//!   projects through the signed ratios `(p_x/p_z, p_y/p_z)`, like the naive signed-z
//!   division that synthesized the observation, and the pixel may lie outside the image.
//!   Only `|p_z| < ε` (on the camera plane) gives a zero residual. Observations too close to
//!   the image plane are filtered out before the solve (see
//!   [`crate::optim::bundle_adjustment`]).

use nalgebra::{Matrix2x3, Vector3};

use super::manifold::{quat_to_rotation, Manifold};
use super::problem::CostFunction;
use crate::scene::{CameraModelId, ParamJacobian};

/// How an observation is projected (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObservationKind {
    Standard,
    Virtual,
}

/// The reprojection error of one observation.
#[derive(Debug, Clone)]
pub struct ReprojectionCost {
    pub model: CameraModelId,
    pub observed: [f64; 2],
    pub kind: ObservationKind,
    pub has_sensor_from_rig: bool,
    manifolds: Vec<Manifold>,
}

impl ReprojectionCost {
    pub fn new(model: CameraModelId, observed: [f64; 2], kind: ObservationKind, has_sensor_from_rig: bool) -> Self {
        let mut manifolds = vec![Manifold::Euclidean(3), Manifold::Pose];
        if has_sensor_from_rig {
            manifolds.push(Manifold::Pose);
        }
        manifolds.push(Manifold::Euclidean(model.num_params()));
        Self { model, observed, kind, has_sensor_from_rig, manifolds }
    }

    /// The camera-frame point `p` for the given blocks.
    pub fn point_in_camera(&self, parameters: &[&[f64]]) -> Vector3<f64> {
        let (p, _, _) = transform(parameters, self.has_sensor_from_rig);
        p
    }
}

#[inline]
fn mat_vec(r: &[[f64; 3]; 3], v: &[f64; 3]) -> [f64; 3] {
    [
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    ]
}

/// `(p, R_r X, (R_r, t_r rotation))` for the blocks.
#[inline]
fn transform(parameters: &[&[f64]], has_sensor: bool) -> (Vector3<f64>, [f64; 3], [[f64; 3]; 3]) {
    let x = [parameters[0][0], parameters[0][1], parameters[0][2]];
    let pr = parameters[1];
    let rr = quat_to_rotation(&pr[..4]);
    let rx = mat_vec(&rr, &x);
    let xr = [rx[0] + pr[4], rx[1] + pr[5], rx[2] + pr[6]];
    let p = if has_sensor {
        let ps = parameters[2];
        let rs = quat_to_rotation(&ps[..4]);
        let v = mat_vec(&rs, &xr);
        Vector3::new(v[0] + ps[4], v[1] + ps[5], v[2] + ps[6])
    } else {
        Vector3::new(xr[0], xr[1], xr[2])
    };
    (p, rx, rr)
}

/// Writes `A · (−[u]×)` (2×3, row-major) into `out[..6]` of a 2×6 pose Jacobian with row
/// stride 6, and `A` into columns 3..6.
#[inline]
fn pose_jacobian(a: &[[f64; 3]; 2], u: &[f64; 3], out: &mut [f64]) {
    for i in 0..2 {
        let r = &a[i];
        // −[u]× columns: (0, −u2, u1), (u2, 0, −u0), (−u1, u0, 0).
        out[i * 6] = -r[1] * u[2] + r[2] * u[1];
        out[i * 6 + 1] = r[0] * u[2] - r[2] * u[0];
        out[i * 6 + 2] = -r[0] * u[1] + r[1] * u[0];
        out[i * 6 + 3] = r[0];
        out[i * 6 + 4] = r[1];
        out[i * 6 + 5] = r[2];
    }
}

impl CostFunction for ReprojectionCost {
    fn num_residuals(&self) -> usize {
        2
    }

    fn parameter_manifolds(&self) -> &[Manifold] {
        &self.manifolds
    }

    fn evaluate(&self, parameters: &[&[f64]], residuals: &mut [f64], jacobians: Option<&mut [&mut [f64]]>) -> bool {
        let (p, rx, rr) = transform(parameters, self.has_sensor_from_rig);
        let params = parameters[parameters.len() - 1];
        let projected = match (self.kind, jacobians.is_some()) {
            (ObservationKind::Standard, true) => self.model.img_from_cam_with_jacobians(params, &p),
            (ObservationKind::Virtual, true) => self.model.img_from_cam_unchecked_with_jacobians(params, &p),
            (ObservationKind::Standard, false) => {
                self.model.img_from_cam(params, &p).map(|xy| (xy, Matrix2x3::zeros(), ParamJacobian::zeros()))
            }
            (ObservationKind::Virtual, false) => {
                self.model.img_from_cam_unchecked(params, &p).map(|xy| (xy, Matrix2x3::zeros(), ParamJacobian::zeros()))
            }
        };
        let Some((xy, jp, jk)) = projected else {
            // COLMAP: a failed projection contributes a zero residual.
            residuals[0] = 0.0;
            residuals[1] = 0.0;
            if let Some(jac) = jacobians {
                for j in jac.iter_mut() {
                    j.iter_mut().for_each(|v| *v = 0.0);
                }
            }
            return true;
        };
        residuals[0] = xy[0] - self.observed[0];
        residuals[1] = xy[1] - self.observed[1];
        let Some(jac) = jacobians else { return true };
        let jpa = [[jp[(0, 0)], jp[(0, 1)], jp[(0, 2)]], [jp[(1, 0)], jp[(1, 1)], jp[(1, 2)]]];
        // A = J_π R_s (or J_π).
        let (a, k_slot) = if self.has_sensor_from_rig {
            let rs = quat_to_rotation(&parameters[2][..4]);
            let mut a = [[0.0; 3]; 2];
            for i in 0..2 {
                for j in 0..3 {
                    a[i][j] = jpa[i][0] * rs[0][j] + jpa[i][1] * rs[1][j] + jpa[i][2] * rs[2][j];
                }
            }
            // Sensor pose: u = R_s X_r = p − t_s.
            let ps = parameters[2];
            let u = [p[0] - ps[4], p[1] - ps[5], p[2] - ps[6]];
            pose_jacobian(&jpa, &u, jac[2]);
            (a, 3)
        } else {
            (jpa, 2)
        };
        // Point: A R_r.
        let jx = &mut jac[0];
        for i in 0..2 {
            for j in 0..3 {
                jx[i * 3 + j] = a[i][0] * rr[0][j] + a[i][1] * rr[1][j] + a[i][2] * rr[2][j];
            }
        }
        pose_jacobian(&a, &rx, jac[1]);
        let k = self.model.num_params();
        let jkk = &mut jac[k_slot];
        for i in 0..2 {
            for j in 0..k {
                jkk[i * k + j] = jk[(i, j)];
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::manifold::Manifold;
    use crate::scene::ALL_CAMERA_MODELS;

    /// Plausible parameters for every model (mild distortion).
    pub(crate) fn test_params(model: CameraModelId) -> Vec<f64> {
        let mut p = model.default_params(800.0, 640, 480);
        let fx = model.focal_length_idxs();
        if fx.len() == 2 {
            p[1] = 820.0;
        }
        let extra: Vec<usize> = model.extra_params_idxs().collect();
        let vals = [0.05, -0.02, 0.001, -0.002, 0.003, 0.01, -0.004, 0.002];
        for (k, &i) in extra.iter().enumerate() {
            p[i] = vals[k % vals.len()];
        }
        p
    }

    fn perturb_and_eval(cost: &ReprojectionCost, blocks: &[Vec<f64>], arg: usize, coord: usize, h: f64) -> [f64; 2] {
        let m = cost.parameter_manifolds()[arg];
        let mut delta = vec![0.0; m.tangent_size()];
        delta[coord] = h;
        let mut moved = blocks[arg].clone();
        m.plus(&blocks[arg], &delta, &mut moved);
        let mut b = blocks.to_vec();
        b[arg] = moved;
        let refs: Vec<&[f64]> = b.iter().map(|v| v.as_slice()).collect();
        let mut r = [0.0; 2];
        assert!(cost.evaluate(&refs, &mut r, None));
        r
    }

    /// Analytic Jacobians (point, pose, sensor pose, intrinsics) of every model against central
    /// finite differences on the manifolds, for standard and virtual (behind-camera) observations.
    #[test]
    fn jacobians_match_finite_differences_for_every_model() {
        let q1 = nalgebra::UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);
        let q2 = nalgebra::UnitQuaternion::from_euler_angles(-0.05, 0.02, 0.1);
        for model in ALL_CAMERA_MODELS {
            for &(kind, sensor) in &[
                (ObservationKind::Standard, false),
                (ObservationKind::Standard, true),
                (ObservationKind::Virtual, false),
                (ObservationKind::Virtual, true),
            ] {
                let cost = ReprojectionCost::new(model, [300.0, 200.0], kind, sensor);
                // A point in front for standard, behind for virtual.
                let z = if kind == ObservationKind::Virtual { -4.0 } else { 4.0 };
                let mut blocks = vec![vec![0.3, -0.2, z], vec![q1.w, q1.i, q1.j, q1.k, 0.1, -0.05, 0.2]];
                if sensor {
                    blocks.push(vec![q2.w, q2.i, q2.j, q2.k, 0.02, 0.01, -0.03]);
                }
                blocks.push(test_params(model));
                let refs: Vec<&[f64]> = blocks.iter().map(|v| v.as_slice()).collect();
                let manifolds = cost.parameter_manifolds().to_vec();
                let mut jac_store: Vec<Vec<f64>> = manifolds.iter().map(|m| vec![0.0; 2 * m.tangent_size()]).collect();
                let mut jac_refs: Vec<&mut [f64]> = jac_store.iter_mut().map(|v| v.as_mut_slice()).collect();
                let mut r = [0.0; 2];
                assert!(cost.evaluate(&refs, &mut r, Some(&mut jac_refs)));
                let p = cost.point_in_camera(&refs);
                assert_eq!(p[2].signum(), z.signum(), "{model}: test point on the wrong side");
                for (arg, m) in manifolds.iter().enumerate() {
                    let t = m.tangent_size();
                    for c in 0..t {
                        let scale =
                            if matches!(m, Manifold::Euclidean(_)) { blocks[arg][c].abs().max(1.0) } else { 1.0 };
                        let h = 1e-6 * scale;
                        let rp = perturb_and_eval(&cost, &blocks, arg, c, h);
                        let rm = perturb_and_eval(&cost, &blocks, arg, c, -h);
                        for i in 0..2 {
                            let fd = (rp[i] - rm[i]) / (2.0 * h);
                            let an = jac_store[arg][i * t + c];
                            let tol = 1e-6 * fd.abs().max(an.abs()).max(1.0);
                            assert!(
                                (fd - an).abs() <= tol,
                                "{model} {kind:?} sensor={sensor} arg {arg} coord {c} row {i}: analytic {an} vs fd {fd}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn failed_projection_gives_zero_residual_and_jacobian() {
        let cost = ReprojectionCost::new(CameraModelId::SimpleRadial, [10.0, 20.0], ObservationKind::Standard, false);
        let blocks = [vec![0.0, 0.0, -3.0], vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], vec![500.0, 320.0, 240.0, 0.01]];
        let refs: Vec<&[f64]> = blocks.iter().map(|v| v.as_slice()).collect();
        let mut j0 = vec![1.0; 6];
        let mut j1 = vec![1.0; 12];
        let mut j2 = vec![1.0; 8];
        let mut jr: Vec<&mut [f64]> = vec![&mut j0, &mut j1, &mut j2];
        let mut r = [1.0; 2];
        assert!(cost.evaluate(&refs, &mut r, Some(&mut jr)));
        assert_eq!(r, [0.0, 0.0]);
        assert!(j0.iter().chain(&j1).chain(&j2).all(|v| *v == 0.0));
        // The virtual kind projects the same point (mirror image in front).
        let v = ReprojectionCost::new(CameraModelId::SimpleRadial, [10.0, 20.0], ObservationKind::Virtual, false);
        assert!(v.evaluate(&refs, &mut r, None));
        assert!((r[0] - 310.0).abs() < 1e-12 && (r[1] - 220.0).abs() < 1e-12, "{r:?}");
    }
}
