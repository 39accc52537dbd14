//! Shared linear-algebra pieces of the DLT-style solvers: Hartley's point normalization and the
//! (approximate) null space of an `N × 9` design matrix.

use nalgebra::{Matrix3, SMatrix, SVector, Vector2};

/// Hartley's normalization (Hartley & Zisserman 2nd ed., §4.4.4; COLMAP's
/// `CenterAndNormalizeImagePoints`): the similarity `T` that moves the centroid to the origin and
/// scales the points so their mean distance from it is `√2`. Apply as `T · (x, y, 1)ᵀ`.
pub fn normalization_transform(points: &[Vector2<f64>]) -> Matrix3<f64> {
    let n = points.len().max(1) as f64;
    let c = points.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let mean_dist = points.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
    let s = if mean_dist > 0.0 { std::f64::consts::SQRT_2 / mean_dist } else { 1.0 };
    Matrix3::new(s, 0.0, -s * c[0], 0.0, s, -s * c[1], 0.0, 0.0, 1.0)
}

/// Applies a normalization transform (an affine similarity) to a point.
#[inline]
pub fn apply_similarity(t: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(t[(0, 0)] * p[0] + t[(0, 2)], t[(1, 1)] * p[1] + t[(1, 2)])
}

/// Accumulates the rows of an `N × 9` linear system `A e = 0` without storing `A`: up to nine rows
/// are kept verbatim (for an exact SVD of the zero-padded square matrix, as the minimal solvers
/// need), and `AᵀA` is always accumulated (for larger `N`).
pub struct Design9 {
    rows: SMatrix<f64, 9, 9>,
    ata: SMatrix<f64, 9, 9>,
    n: usize,
}

impl Default for Design9 {
    fn default() -> Self {
        Self::new()
    }
}

impl Design9 {
    pub fn new() -> Self {
        Self { rows: SMatrix::zeros(), ata: SMatrix::zeros(), n: 0 }
    }

    #[inline]
    pub fn push(&mut self, row: &[f64; 9]) {
        if self.n < 9 {
            for (j, v) in row.iter().enumerate() {
                self.rows[(self.n, j)] = *v;
            }
        }
        for (i, ri) in row.iter().enumerate() {
            for (j, rj) in row.iter().enumerate().skip(i) {
                self.ata[(i, j)] += ri * rj;
            }
        }
        self.n += 1;
    }

    /// The right singular vectors of `A`, ordered by **increasing** singular value (so the
    /// null-space basis comes first). `None` if the decomposition failed.
    pub fn right_singular_vectors_ascending(&self) -> Option<[SVector<f64, 9>; 9]> {
        // nalgebra's SVD/eigen iterations are uncapped: never feed them non-finite entries.
        if !(self.rows.iter().all(|v| v.is_finite()) && self.ata.iter().all(|v| v.is_finite())) {
            return None;
        }
        let mut out = [SVector::<f64, 9>::zeros(); 9];
        if self.n <= 9 {
            let svd = self.rows.svd(false, true);
            let vt = svd.v_t?;
            let mut order: [usize; 9] = [0, 1, 2, 3, 4, 5, 6, 7, 8];
            order.sort_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]));
            for (k, &i) in order.iter().enumerate() {
                out[k] = vt.row(i).transpose();
            }
        } else {
            let mut ata = self.ata;
            for i in 0..9 {
                for j in 0..i {
                    ata[(i, j)] = ata[(j, i)];
                }
            }
            let eig = ata.symmetric_eigen();
            let mut order: [usize; 9] = [0, 1, 2, 3, 4, 5, 6, 7, 8];
            order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
            for (k, &i) in order.iter().enumerate() {
                out[k] = eig.eigenvectors.column(i).into_owned();
            }
        }
        if out.iter().all(|v| v.iter().all(|x| x.is_finite())) {
            Some(out)
        } else {
            None
        }
    }
}

impl Design9 {
    /// The exact null space of a system with exactly `9 − K` rows (a minimal sample), by
    /// Gauss–Jordan elimination with partial pivoting: for each free column `f`, `v_f = 1` and
    /// `v_p = −A'_{p f}` on the pivot columns of the reduced matrix `A'`. The basis is not
    /// orthonormal, which the minimal solvers do not need. `None` when the rows are (numerically)
    /// rank-deficient or the row count is not `9 − K`; callers then fall back to the SVD.
    pub fn exact_null_space<const K: usize>(&self) -> Option<[SVector<f64, 9>; K]> {
        let r = 9 - K;
        if self.n != r {
            return None;
        }
        let mut a = self.rows;
        let scale = a.amax();
        if !(scale > 0.0 && scale.is_finite()) {
            return None;
        }
        let mut pivot_cols = [0usize; 9];
        let mut row = 0;
        let mut free = [0usize; 9];
        let mut nfree = 0;
        for col in 0..9 {
            if row == r {
                free[nfree] = col;
                nfree += 1;
                continue;
            }
            let mut best = row;
            for i in row + 1..r {
                if a[(i, col)].abs() > a[(best, col)].abs() {
                    best = i;
                }
            }
            if a[(best, col)].abs() <= 1e-12 * scale {
                free[nfree] = col;
                nfree += 1;
                continue;
            }
            a.swap_rows(row, best);
            let inv = 1.0 / a[(row, col)];
            for j in col..9 {
                a[(row, j)] *= inv;
            }
            for i in 0..r {
                if i != row {
                    let f = a[(i, col)];
                    if f != 0.0 {
                        for j in col..9 {
                            a[(i, j)] -= f * a[(row, j)];
                        }
                    }
                }
            }
            pivot_cols[row] = col;
            row += 1;
        }
        if nfree != K || row != r {
            return None;
        }
        let mut out = [SVector::<f64, 9>::zeros(); K];
        for (k, v) in out.iter_mut().enumerate() {
            let f = free[k];
            v[f] = 1.0;
            for i in 0..r {
                v[pivot_cols[i]] = -a[(i, f)];
            }
            let n = v.norm();
            *v /= n;
        }
        Some(out)
    }
}

/// A 3×3 matrix from nine row-major entries.
#[inline]
pub fn mat3_from_row_major(v: &SVector<f64, 9>) -> Matrix3<f64> {
    Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8])
}
