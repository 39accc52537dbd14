//! The essential matrix from five or more calibrated correspondences (Nistér 2004, "An efficient
//! solution to the five-point relative pose problem", PAMI; COLMAP's
//! `EssentialMatrixFivePointEstimator`).
//!
//! 1. Each correspondence (normalized coordinates `x₁`, `x₂`) gives one row of `x₂ᵀ E x₁ = 0`
//!    in the nine row-major entries of `E`; the four right singular vectors with the smallest
//!    singular values span the (approximate, for `N > 5`) null space: `E = x X + y Y + z Z + W`.
//! 2. The cubic constraints `det E = 0` and `2 E Eᵀ E − tr(E Eᵀ) E = 0` give ten equations in
//!    the twenty monomials of degree ≤ 3 in `(x, y, z)`, in Nistér's order
//!    `x³ y³ x²y xy² x²z x² y²z y² xyz xy | xz² xz x yz² yz y z³ z² z 1`.
//! 3. Gauss–Jordan elimination of the first ten monomials; rows `e − z f`, `g − z h`, `i − z j`
//!    (Nistér's ⟨k⟩, ⟨l⟩, ⟨m⟩) form `B(z) (x, y, 1)ᵀ = 0` with a 3×3 matrix of polynomials in
//!    `z` (degrees 3, 3, 4 per row); `det B(z)` is of degree 10.
//! 4. Each real root `z` gives `(x, y)` from the null vector of `B(z)` and one essential matrix.
//!
//! The same code is the non-minimal (local) estimator for `N > 5`, as in COLMAP.

use nalgebra::{Matrix3, SMatrix, Vector2};

use super::linear::{mat3_from_row_major, Design9};
use super::poly;
use super::ransac::Estimator;
use super::sampson::squared_sampson_error;

/// Monomial exponents `(a, b, c)` of `xᵃ yᵇ zᶜ` in Nistér's order.
const MONOMIALS: [(u8, u8, u8); 20] = [
    (3, 0, 0),
    (0, 3, 0),
    (2, 1, 0),
    (1, 2, 0),
    (2, 0, 1),
    (2, 0, 0),
    (0, 2, 1),
    (0, 2, 0),
    (1, 1, 1),
    (1, 1, 0),
    (1, 0, 2),
    (1, 0, 1),
    (1, 0, 0),
    (0, 1, 2),
    (0, 1, 1),
    (0, 1, 0),
    (0, 0, 3),
    (0, 0, 2),
    (0, 0, 1),
    (0, 0, 0),
];

/// Index of `xᵃ yᵇ zᶜ` (total degree ≤ 3) in a dense `4 × 4 × 4` exponent cube.
#[inline]
const fn cube(a: usize, b: usize, c: usize) -> usize {
    a * 16 + b * 4 + c
}

/// A polynomial of degree ≤ 3 in `(x, y, z)` stored densely by exponent (`cube`), with the
/// list of non-zero slots kept short by construction: linear polys touch 4 slots, quadratic 10.
#[derive(Clone, Copy)]
struct P3 {
    c: [f64; 64],
}

impl P3 {
    const ZERO: P3 = P3 { c: [0.0; 64] };
    /// `a x + b y + c z + d`.
    fn linear(a: f64, b: f64, c: f64, d: f64) -> Self {
        let mut p = Self::ZERO;
        p.c[cube(1, 0, 0)] = a;
        p.c[cube(0, 1, 0)] = b;
        p.c[cube(0, 0, 1)] = c;
        p.c[cube(0, 0, 0)] = d;
        p
    }
    fn add(&self, o: &Self) -> Self {
        let mut p = *self;
        for i in 0..64 {
            p.c[i] += o.c[i];
        }
        p
    }
    fn sub(&self, o: &Self) -> Self {
        let mut p = *self;
        for i in 0..64 {
            p.c[i] -= o.c[i];
        }
        p
    }
    fn scale(&self, s: f64) -> Self {
        let mut p = *self;
        for v in p.c.iter_mut() {
            *v *= s;
        }
        p
    }
    /// Product, with terms of total degree > 3 dropped (never produced here: the caller only
    /// multiplies up to degree 3).
    fn mul(&self, o: &Self, deg_self: usize, deg_o: usize) -> Self {
        let mut p = Self::ZERO;
        for (a1, b1, c1) in exps(deg_self) {
            let u = self.c[cube(a1, b1, c1)];
            if u == 0.0 {
                continue;
            }
            for (a2, b2, c2) in exps(deg_o) {
                let v = o.c[cube(a2, b2, c2)];
                if v != 0.0 {
                    p.c[cube(a1 + a2, b1 + b2, c1 + c2)] += u * v;
                }
            }
        }
        p
    }
}

/// All exponents of total degree ≤ `d` (d ≤ 3).
fn exps(d: usize) -> impl Iterator<Item = (usize, usize, usize)> {
    (0..=d).flat_map(move |a| (0..=d - a).flat_map(move |b| (0..=d - a - b).map(move |c| (a, b, c))))
}

/// Squared Sampson error in normalized coordinates; `x` are points of image 1, `y` of image 2.
#[derive(Debug, Clone, Copy, Default)]
pub struct EssentialFivePoint;

impl EssentialFivePoint {
    /// The essential matrices consistent with `x1[i] ↔ x2[i]` (normalized coordinates, ≥ 5).
    pub fn solve(x1: &[Vector2<f64>], x2: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        if x1.len() < 5 || x1.len() != x2.len() {
            return;
        }
        let mut design = Design9::new();
        for (a, b) in x1.iter().zip(x2) {
            design.push(&[b[0] * a[0], b[0] * a[1], b[0], b[1] * a[0], b[1] * a[1], b[1], a[0], a[1], 1.0]);
        }
        let Some(v) = design.right_singular_vectors_ascending() else { return };
        // X, Y, Z, W with W the smallest singular vector (COLMAP: the last column of V), so that the
        // noise-free over-determined case (E = W) is representable with w = 1.
        let basis = [v[3], v[2], v[1], v[0]];
        // E entries as linear polynomials x X_k + y Y_k + z Z_k + W_k.
        let mut e = [[P3::ZERO; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                let k = 3 * i + j;
                e[i][j] = P3::linear(basis[0][k], basis[1][k], basis[2][k], basis[3][k]);
            }
        }
        // det(E) (cubic).
        let minor = |a: &P3, b: &P3, c: &P3, d: &P3| a.mul(b, 1, 1).sub(&c.mul(d, 1, 1));
        let det = e[0][0]
            .mul(&minor(&e[1][1], &e[2][2], &e[1][2], &e[2][1]), 1, 2)
            .sub(&e[0][1].mul(&minor(&e[1][0], &e[2][2], &e[1][2], &e[2][0]), 1, 2))
            .add(&e[0][2].mul(&minor(&e[1][0], &e[2][1], &e[1][1], &e[2][0]), 1, 2));
        // E Eᵀ (quadratic) and (E Eᵀ − ½ tr(E Eᵀ) I) E (cubic).
        let mut eet = [[P3::ZERO; 3]; 3];
        for i in 0..3 {
            for j in i..3 {
                let mut s = P3::ZERO;
                for k in 0..3 {
                    s = s.add(&e[i][k].mul(&e[j][k], 1, 1));
                }
                eet[i][j] = s;
                eet[j][i] = s;
            }
        }
        let half_trace = eet[0][0].add(&eet[1][1]).add(&eet[2][2]).scale(0.5);
        for i in 0..3 {
            eet[i][i] = eet[i][i].sub(&half_trace);
        }
        let mut a = SMatrix::<f64, 10, 20>::zeros();
        for (col, &(x, y, z)) in MONOMIALS.iter().enumerate() {
            a[(0, col)] = det.c[cube(x as usize, y as usize, z as usize)];
        }
        for i in 0..3 {
            for j in 0..3 {
                let mut s = P3::ZERO;
                for k in 0..3 {
                    s = s.add(&eet[i][k].mul(&e[k][j], 2, 1));
                }
                for (col, &(x, y, z)) in MONOMIALS.iter().enumerate() {
                    a[(1 + 3 * i + j, col)] = s.c[cube(x as usize, y as usize, z as usize)];
                }
            }
        }
        // Gauss–Jordan: [I | AA] with AA = A[:, :10]⁻¹ A[:, 10:].
        let lhs: SMatrix<f64, 10, 10> = a.fixed_view::<10, 10>(0, 0).into_owned();
        let rhs: SMatrix<f64, 10, 10> = a.fixed_view::<10, 10>(0, 10).into_owned();
        let Some(aa) = lhs.full_piv_lu().solve(&rhs) else { return };
        // Polynomials in z (lowest degree first) of B(z): rows k = e − z f, l = g − z h, m = i − z j.
        let mut b = [[[0.0f64; 5]; 3]; 3];
        for (r, &(top, bot)) in [(4usize, 5usize), (6, 7), (8, 9)].iter().enumerate() {
            for (c, &off) in [0usize, 3].iter().enumerate() {
                // coefficient of x (c = 0) or y (c = 1): top·(z², z, 1) − z·bot·(z², z, 1)
                b[r][c][3] = -aa[(bot, off)];
                b[r][c][2] = aa[(top, off)] - aa[(bot, off + 1)];
                b[r][c][1] = aa[(top, off + 1)] - aa[(bot, off + 2)];
                b[r][c][0] = aa[(top, off + 2)];
            }
            // constant part: top·(z³, z², z, 1) − z·bot·(z³, z², z, 1)
            b[r][2][4] = -aa[(bot, 6)];
            b[r][2][3] = aa[(top, 6)] - aa[(bot, 7)];
            b[r][2][2] = aa[(top, 7)] - aa[(bot, 8)];
            b[r][2][1] = aa[(top, 8)] - aa[(bot, 9)];
            b[r][2][0] = aa[(top, 9)];
        }
        let pm = |p: &[f64; 5], q: &[f64; 5]| {
            let mut o = [0.0; 9];
            for i in 0..5 {
                for j in 0..5 {
                    if i + j < 9 {
                        o[i + j] += p[i] * q[j];
                    }
                }
            }
            o
        };
        let sub9 = |p: [f64; 9], q: [f64; 9]| {
            let mut o = [0.0; 9];
            for i in 0..9 {
                o[i] = p[i] - q[i];
            }
            o
        };
        let trunc5 = |p: [f64; 9]| {
            let mut o = [0.0; 5];
            o.copy_from_slice(&p[..5]);
            o
        };
        let mul_deg = |p: &[f64; 5], q: [f64; 9]| {
            let mut o = [0.0; 11];
            for i in 0..5 {
                for j in 0..9 {
                    if i + j < 11 {
                        o[i + j] += p[i] * q[j];
                    }
                }
            }
            o
        };
        // Cofactors of the first row: degrees 7, 7, 6 (fit in 9 slots).
        let c0 = sub9(pm(&b[1][1], &b[2][2]), pm(&b[1][2], &b[2][1]));
        let c1 = sub9(pm(&b[1][0], &b[2][2]), pm(&b[1][2], &b[2][0]));
        let c2 = sub9(pm(&b[1][0], &b[2][1]), pm(&b[1][1], &b[2][0]));
        let _ = trunc5;
        let t0 = mul_deg(&b[0][0], c0);
        let t1 = mul_deg(&b[0][1], c1);
        let t2 = mul_deg(&b[0][2], c2);
        let mut detb = [0.0f64; 11];
        for i in 0..11 {
            detb[i] = t0[i] - t1[i] + t2[i];
        }
        let mut high_first = [0.0f64; 11];
        for i in 0..11 {
            high_first[i] = detb[10 - i];
        }
        let mut roots = [0.0f64; 10];
        let nroots = poly::real_roots(&high_first, &mut roots);
        let eval5 = |p: &[f64; 5], z: f64| p.iter().rev().fold(0.0, |acc, &c| acc * z + c);
        for &z in &roots[..nroots] {
            let mut bz = Matrix3::zeros();
            for r in 0..3 {
                for c in 0..3 {
                    bz[(r, c)] = eval5(&b[r][c], z);
                }
            }
            // Null vector of B(z): the largest cross product of two rows.
            let r0 = bz.row(0).transpose();
            let r1 = bz.row(1).transpose();
            let r2 = bz.row(2).transpose();
            let cands = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
            let nv =
                cands.iter().max_by(|p, q| p.norm_squared().total_cmp(&q.norm_squared())).copied().unwrap_or_default();
            if nv[2].abs() < 1e-12 * nv.norm() || nv[2] == 0.0 {
                continue;
            }
            let x = nv[0] / nv[2];
            let y = nv[1] / nv[2];
            let ev = basis[0] * x + basis[1] * y + basis[2] * z + basis[3];
            let em = mat3_from_row_major(&ev);
            let norm = em.norm();
            if norm > 0.0 && norm.is_finite() {
                models.push(em / norm);
            }
        }
    }
}

impl Estimator for EssentialFivePoint {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = Matrix3<f64>;
    const MIN_NUM_SAMPLES: usize = 5;

    fn estimate(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        Self::solve(x, y, models);
    }

    fn residuals(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], model: &Matrix3<f64>, residuals: &mut [f64]) {
        for ((r, a), b) in residuals.iter_mut().zip(x).zip(y) {
            *r = squared_sampson_error(model, a, b);
        }
    }
}

/// `E = [t]ₓ R` for `cam2_from_cam1 = (R, t)` (COLMAP's `EssentialMatrixFromPose`).
pub fn essential_from_pose(r: &Matrix3<f64>, t: &nalgebra::Vector3<f64>) -> Matrix3<f64> {
    let tx = Matrix3::new(0.0, -t[2], t[1], t[2], 0.0, -t[0], -t[1], t[0], 0.0);
    tx * r
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{random_calibrated_pair, same_up_to_scale};
    use super::*;

    #[test]
    fn five_point_recovers_exact_essential_over_many_seeds() {
        let mut ok = 0;
        let trials = 50;
        for seed in 0..trials {
            let (e_true, x1, x2) = random_calibrated_pair(seed, 5, 0.0);
            let mut models = Vec::new();
            EssentialFivePoint::solve(&x1, &x2, &mut models);
            assert!(models.len() <= 10);
            if models.iter().any(|m| same_up_to_scale(m, &e_true, 1e-6)) {
                ok += 1;
            }
        }
        // The polynomial root finding may lose a solution in rare ill-conditioned draws.
        assert!(ok >= trials - 1, "recovered {ok}/{trials}");
    }

    #[test]
    fn non_minimal_recovers_essential_from_many_points() {
        for seed in 100..110 {
            let (e_true, x1, x2) = random_calibrated_pair(seed, 40, 0.0);
            let mut models = Vec::new();
            EssentialFivePoint::solve(&x1, &x2, &mut models);
            assert!(models.iter().any(|m| same_up_to_scale(m, &e_true, 1e-6)), "seed {seed}");
        }
    }

    #[test]
    fn solutions_satisfy_epipolar_and_trace_constraints() {
        let (_, x1, x2) = random_calibrated_pair(7, 5, 0.0);
        let mut models = Vec::new();
        EssentialFivePoint::solve(&x1, &x2, &mut models);
        assert!(!models.is_empty());
        for e in &models {
            for (a, b) in x1.iter().zip(&x2) {
                assert!(squared_sampson_error(e, a, b) < 1e-16);
            }
            let svd = e.svd(false, false);
            let mut s: Vec<f64> = svd.singular_values.iter().copied().collect();
            s.sort_by(|a, b| b.total_cmp(a));
            assert!((s[0] - s[1]).abs() < 1e-6 * s[0] && s[2] < 1e-6 * s[0], "{s:?}");
        }
    }
}
