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
use super::sampson::squared_sampson_errors;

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

/// Exponents of the linear monomials `x y z 1`.
const LIN: [(u8, u8, u8); 4] = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)];
/// Exponents of the quadratic monomials `x² y² z² xy xz yz x y z 1`.
const QUAD: [(u8, u8, u8); 10] =
    [(2, 0, 0), (0, 2, 0), (0, 0, 2), (1, 1, 0), (1, 0, 1), (0, 1, 1), (1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)];

const fn find<const N: usize>(list: &[(u8, u8, u8); N], e: (u8, u8, u8)) -> usize {
    let mut i = 0;
    while i < N {
        if list[i].0 == e.0 && list[i].1 == e.1 && list[i].2 == e.2 {
            return i;
        }
        i += 1;
    }
    panic!("monomial not in list")
}

/// `LIN[i] · LIN[j]` as an index into `QUAD`.
const LL: [[usize; 4]; 4] = {
    let mut t = [[0; 4]; 4];
    let mut i = 0;
    while i < 4 {
        let mut j = 0;
        while j < 4 {
            t[i][j] = find(&QUAD, (LIN[i].0 + LIN[j].0, LIN[i].1 + LIN[j].1, LIN[i].2 + LIN[j].2));
            j += 1;
        }
        i += 1;
    }
    t
};

/// `LIN[i] · QUAD[j]` as an index into `MONOMIALS`.
const LQ: [[usize; 10]; 4] = {
    let mut t = [[0; 10]; 4];
    let mut i = 0;
    while i < 4 {
        let mut j = 0;
        while j < 10 {
            t[i][j] = find(&MONOMIALS, (LIN[i].0 + QUAD[j].0, LIN[i].1 + QUAD[j].1, LIN[i].2 + QUAD[j].2));
            j += 1;
        }
        i += 1;
    }
    t
};

type Lin = [f64; 4];
type Quad = [f64; 10];
type Cubic = [f64; 20];

#[inline]
fn mul_ll(a: &Lin, b: &Lin, out: &mut Quad, sign: f64) {
    for i in 0..4 {
        for j in 0..4 {
            out[LL[i][j]] += sign * a[i] * b[j];
        }
    }
}

#[inline]
fn mul_lq(a: &Lin, b: &Quad, out: &mut Cubic, sign: f64) {
    for i in 0..4 {
        for j in 0..10 {
            out[LQ[i][j]] += sign * a[i] * b[j];
        }
    }
}

/// The ten cubic constraints (`det E`, then the nine entries of `(E Eᵀ − ½ tr(E Eᵀ) I) E`) in the
/// monomials of [`MONOMIALS`], for `E = x X + y Y + z Z + W` given entry-wise as linear forms.
fn constraint_matrix(e: &[[Lin; 3]; 3]) -> SMatrix<f64, 10, 20> {
    let mut a = SMatrix::<f64, 10, 20>::zeros();
    let minor = |r1: usize, c1: usize, r2: usize, c2: usize| {
        let mut q = [0.0; 10];
        mul_ll(&e[r1][c1], &e[r2][c2], &mut q, 1.0);
        mul_ll(&e[r1][c2], &e[r2][c1], &mut q, -1.0);
        q
    };
    let mut det = [0.0; 20];
    mul_lq(&e[0][0], &minor(1, 1, 2, 2), &mut det, 1.0);
    mul_lq(&e[0][1], &minor(1, 0, 2, 2), &mut det, -1.0);
    mul_lq(&e[0][2], &minor(1, 0, 2, 1), &mut det, 1.0);
    for (c, v) in det.iter().enumerate() {
        a[(0, c)] = *v;
    }
    let mut eet = [[[0.0; 10]; 3]; 3];
    for i in 0..3 {
        for j in i..3 {
            let mut q = [0.0; 10];
            for (a, b) in e[i].iter().zip(&e[j]) {
                mul_ll(a, b, &mut q, 1.0);
            }
            eet[i][j] = q;
            eet[j][i] = q;
        }
    }
    let mut half_trace = [0.0; 10];
    for m in 0..10 {
        half_trace[m] = 0.5 * (eet[0][0][m] + eet[1][1][m] + eet[2][2][m]);
    }
    for (i, row) in eet.iter_mut().enumerate() {
        for m in 0..10 {
            row[i][m] -= half_trace[m];
        }
    }
    for i in 0..3 {
        for j in 0..3 {
            let mut c = [0.0; 20];
            for k in 0..3 {
                mul_lq(&e[k][j], &eet[i][k], &mut c, 1.0);
            }
            for (col, v) in c.iter().enumerate() {
                a[(1 + 3 * i + j, col)] = *v;
            }
        }
    }
    a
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
        // X, Y, Z, W. Minimal sample: the exact null space by elimination. Otherwise W is the
        // smallest singular vector (COLMAP: the last column of V), so that the noise-free
        // over-determined case (E = W) is representable with w = 1.
        let basis = match design.exact_null_space::<4>() {
            Some(mut b) => {
                // Orthonormalize (Gram–Schmidt): the elimination basis is skewed, which hurts the
                // conditioning of the Gröbner step; W is taken from the last vector.
                for i in 0..4 {
                    for j in 0..i {
                        let d = b[i].dot(&b[j]);
                        let bj = b[j];
                        b[i] -= bj * d;
                    }
                    let n = b[i].norm();
                    b[i] /= n;
                }
                b
            }
            None => {
                let Some(v) = design.right_singular_vectors_ascending() else { return };
                [v[3], v[2], v[1], v[0]]
            }
        };
        // E entries as linear polynomials x X_k + y Y_k + z Z_k + W_k.
        let mut e = [[[0.0; 4]; 3]; 3];
        for (i, row) in e.iter_mut().enumerate() {
            for (j, entry) in row.iter_mut().enumerate() {
                let k = 3 * i + j;
                *entry = [basis[0][k], basis[1][k], basis[2][k], basis[3][k]];
            }
        }
        let a = constraint_matrix(&e);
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
        squared_sampson_errors(model, x, y, residuals);
    }
}

/// `E = [t]ₓ R` for `cam2_from_cam1 = (R, t)` (COLMAP's `EssentialMatrixFromPose`).
pub fn essential_from_pose(r: &Matrix3<f64>, t: &nalgebra::Vector3<f64>) -> Matrix3<f64> {
    let tx = Matrix3::new(0.0, -t[2], t[1], t[2], 0.0, -t[0], -t[1], t[0], 0.0);
    tx * r
}

#[cfg(test)]
mod tests {
    use super::super::sampson::squared_sampson_error;
    use super::super::test_util::{random_calibrated_pair, same_up_to_scale};
    use super::*;

    #[test]
    fn five_point_recovers_exact_essential_over_many_seeds() {
        let mut ok = 0;
        let trials = 200;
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
        assert!(ok >= trials - 2, "recovered {ok}/{trials}");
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
