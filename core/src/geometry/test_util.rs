//! Synthetic scenes for the geometry unit tests (seeded, noise-free unless asked).

use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::essential::essential_from_pose;

/// Focal length and principal point of the synthetic pixel cameras.
pub const F_PX: f64 = 500.0;
pub const CX: f64 = 320.0;
pub const CY: f64 = 240.0;

pub fn k_matrix() -> Matrix3<f64> {
    Matrix3::new(F_PX, 0.0, CX, 0.0, F_PX, CY, 0.0, 0.0, 1.0)
}

/// A random relative pose `cam2_from_cam1` with a rotation of up to ~23° and a unit baseline.
pub fn random_pose(rng: &mut ChaCha8Rng) -> (Matrix3<f64>, Vector3<f64>) {
    let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
    let r = Rotation3::new(axis * 0.23).into_inner();
    let t =
        Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3)).normalize();
    (r, t)
}

/// A random point in front of camera 1 (depth 3..10) that is also in front of camera 2.
pub fn random_point(rng: &mut ChaCha8Rng, r: &Matrix3<f64>, t: &Vector3<f64>) -> Vector3<f64> {
    loop {
        let z = rng.random_range(3.0..10.0);
        let p = Vector3::new(rng.random_range(-0.5..0.5) * z, rng.random_range(-0.4..0.4) * z, z);
        if (r * p + t)[2] > 0.5 {
            return p;
        }
    }
}

/// `(E, x1, x2)`: `n` correspondences in normalized coordinates and the true essential matrix.
pub fn random_calibrated_pair(seed: u64, n: usize, noise: f64) -> (Matrix3<f64>, Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (r, t) = random_pose(&mut rng);
    let mut x1 = Vec::with_capacity(n);
    let mut x2 = Vec::with_capacity(n);
    for _ in 0..n {
        let p = random_point(&mut rng, &r, &t);
        let q = r * p + t;
        let mut a = Vector2::new(p[0] / p[2], p[1] / p[2]);
        let mut b = Vector2::new(q[0] / q[2], q[1] / q[2]);
        if noise > 0.0 {
            a += Vector2::new(rng.random_range(-noise..noise), rng.random_range(-noise..noise));
            b += Vector2::new(rng.random_range(-noise..noise), rng.random_range(-noise..noise));
        }
        x1.push(a);
        x2.push(b);
    }
    (essential_from_pose(&r, &t), x1, x2)
}

/// `(F, x1, x2)` in pixels of two cameras with [`k_matrix`].
pub fn random_pixel_pair(seed: u64, n: usize, noise_px: f64) -> (Matrix3<f64>, Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
    let (e, x1, x2) = random_calibrated_pair(seed, n, noise_px / F_PX);
    let k = k_matrix();
    let k_inv = k.try_inverse().expect("invertible K");
    let f = k_inv.transpose() * e * k_inv;
    let px = |p: &Vector2<f64>| Vector2::new(F_PX * p[0] + CX, F_PX * p[1] + CY);
    (f, x1.iter().map(px).collect(), x2.iter().map(px).collect())
}

/// `a ~ b` up to a non-zero scale (either sign), compared after Frobenius normalization.
pub fn same_up_to_scale(a: &Matrix3<f64>, b: &Matrix3<f64>, tol: f64) -> bool {
    let a = a / a.norm();
    let b = b / b.norm();
    (a - b).norm().min((a + b).norm()) < tol
}
