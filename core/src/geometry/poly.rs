//! Real roots of small univariate polynomials (degree ≤ 10) for the minimal solvers.
//!
//! The roots are the eigenvalues of the companion matrix (as COLMAP's
//! `FindPolynomialRootsCompanionMatrix`), computed on the stack with nalgebra's real Schur
//! decomposition, then polished by a few Newton steps on the original polynomial.

use nalgebra::{Complex, SMatrix};

/// Coefficients are highest degree first: `c[0] xⁿ + c[1] xⁿ⁻¹ + … + c[n]`.
#[inline]
pub fn eval(c: &[f64], x: f64) -> f64 {
    c.iter().fold(0.0, |acc, &ci| acc * x + ci)
}

#[inline]
fn eval_with_derivative(c: &[f64], x: f64) -> (f64, f64) {
    let mut p = 0.0;
    let mut dp = 0.0;
    for &ci in c {
        dp = dp * x + p;
        p = p * x + ci;
    }
    (p, dp)
}

/// Relative size below which an imaginary part counts as zero.
const IMAG_TOL: f64 = 1e-8;

/// Eigenvalues of the companion matrix of `xᴺ + a₁ xᴺ⁻¹ + … + a_N` (first row `−a`, ones on the
/// sub-diagonal); the real ones are written to `out`. A macro because nalgebra's fixed-size
/// eigenvalue routine needs a concrete dimension.
macro_rules! companion_roots {
    ($n:literal, $tail:expr, $out:expr) => {{
        let tail: &[f64] = $tail;
        let out: &mut [f64; 10] = $out;
        let mut m = SMatrix::<f64, $n, $n>::zeros();
        for j in 0..$n {
            m[(0, j)] = -tail[j];
        }
        for i in 1..$n {
            m[(i, i - 1)] = 1.0;
        }
        let eig = m.complex_eigenvalues();
        let mut count = 0;
        for z in eig.iter() {
            let z: &Complex<f64> = z;
            if z.im.abs() <= IMAG_TOL * (1.0 + z.re.abs()) {
                out[count] = z.re;
                count += 1;
            }
        }
        count
    }};
}

/// The real roots of `c` (highest degree first, at most degree 10), written to `out`; returns their
/// count. Leading coefficients that are zero relative to the largest one are dropped.
pub fn real_roots(c: &[f64], out: &mut [f64; 10]) -> usize {
    let scale = c.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if scale == 0.0 || !scale.is_finite() {
        return 0;
    }
    let mut start = 0;
    while start < c.len() && c[start].abs() <= 1e-14 * scale {
        start += 1;
    }
    let c = &c[start..];
    if c.len() < 2 {
        return 0;
    }
    let deg = c.len() - 1;
    assert!(deg <= 10, "real_roots supports degree ≤ 10");
    let mut tail = [0.0; 10];
    for i in 0..deg {
        tail[i] = c[i + 1] / c[0];
    }
    // The Schur iteration behind `complex_eigenvalues` has no iteration cap: never feed it
    // non-finite entries.
    if !tail[..deg].iter().all(|v| v.is_finite()) {
        return 0;
    }
    let count = match deg {
        1 => {
            out[0] = -tail[0];
            1
        }
        2 => companion_roots!(2, &tail[..2], out),
        3 => companion_roots!(3, &tail[..3], out),
        4 => companion_roots!(4, &tail[..4], out),
        5 => companion_roots!(5, &tail[..5], out),
        6 => companion_roots!(6, &tail[..6], out),
        7 => companion_roots!(7, &tail[..7], out),
        8 => companion_roots!(8, &tail[..8], out),
        9 => companion_roots!(9, &tail[..9], out),
        _ => companion_roots!(10, &tail[..10], out),
    };
    for r in out.iter_mut().take(count) {
        for _ in 0..3 {
            let (p, dp) = eval_with_derivative(c, *r);
            if dp == 0.0 {
                break;
            }
            let step = p / dp;
            if !step.is_finite() {
                break;
            }
            *r -= step;
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_real_roots_of_products() {
        // (x − 1)(x + 2)(x − 3)(x² + 1) = x⁵ − 2x⁴ − 4x³ + 4x² − 5x + 6
        let c = [1.0, -2.0, -4.0, 4.0, -5.0, 6.0];
        let mut out = [0.0; 10];
        let n = real_roots(&c, &mut out);
        let mut r: Vec<f64> = out[..n].to_vec();
        r.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert_eq!(r.len(), 3);
        for (a, b) in r.iter().zip([-2.0, 1.0, 3.0]) {
            assert!((a - b).abs() < 1e-10, "{a} vs {b}");
        }
    }

    #[test]
    fn non_finite_coefficients_give_no_roots() {
        let mut out = [0.0; 10];
        assert_eq!(real_roots(&[1.0, f64::NAN, 2.0], &mut out), 0);
        assert_eq!(real_roots(&[1.0, f64::INFINITY, 2.0], &mut out), 0);
    }

    #[test]
    fn drops_zero_leading_coefficients() {
        let mut out = [0.0; 10];
        let n = real_roots(&[0.0, 0.0, 2.0, -4.0], &mut out);
        assert_eq!(n, 1);
        assert!((out[0] - 2.0).abs() < 1e-12);
    }
}
