//! Sparse symmetric positive-definite solves for the averaging problems.
//!
//! The normal equations of rotation and similarity averaging keep one sparsity pattern over all
//! their (re-weighted) iterations, so the pattern is analysed once ([`SpdPattern`], lower
//! triangle, CSC) and only values change. Two back ends:
//!
//! * **direct** — faer 0.24's supernodal sparse Cholesky `LLᵀ` with an AMD fill-reducing
//!   ordering, symbolic factorization reused (design/crates.md §1);
//! * **iterative** — Jacobi-preconditioned conjugate gradients (Hestenes–Stiefel; Saad,
//!   *Iterative Methods for Sparse Linear Systems*, alg. 9.1), used when the Cholesky factor
//!   would exceed [`SpdSolverOptions::max_factor_entries`] values (graphs with long-range edges
//!   fill in to a dense factor, crates.md §1).

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};

use super::EstimatorError;

/// The lower-triangular (row ≥ column) CSC pattern of a symmetric `n × n` matrix; the diagonal is
/// always present.
#[derive(Debug, Clone)]
pub struct SpdPattern {
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
}

impl SpdPattern {
    /// The pattern holding the diagonal and every `(r, c)` given (either triangle; duplicates ok).
    pub fn new(n: usize, entries: impl IntoIterator<Item = (usize, usize)>) -> Self {
        let mut cols: Vec<Vec<usize>> = (0..n).map(|c| vec![c]).collect();
        for (r, c) in entries {
            let (r, c) = if r >= c { (r, c) } else { (c, r) };
            cols[c].push(r);
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for mut col in cols {
            col.sort_unstable();
            col.dedup();
            row_idx.extend_from_slice(&col);
            col_ptr.push(row_idx.len());
        }
        Self { n, col_ptr, row_idx }
    }

    pub fn dim(&self) -> usize {
        self.n
    }

    /// Number of stored (lower-triangle) entries.
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    /// Index into the value array of entry `(r, c)` (either triangle), if it is in the pattern.
    pub fn slot(&self, r: usize, c: usize) -> Option<usize> {
        let (r, c) = if r >= c { (r, c) } else { (c, r) };
        if c >= self.n {
            return None;
        }
        let (lo, hi) = (self.col_ptr[c], self.col_ptr[c + 1]);
        self.row_idx[lo..hi].binary_search(&r).ok().map(|k| lo + k)
    }

    /// Index of the diagonal entry `(i, i)` (always present: the first of its column).
    pub fn diag_slot(&self, i: usize) -> usize {
        self.col_ptr[i]
    }

    /// `y = A x` for the symmetric matrix with these lower-triangle `values`.
    pub fn mul(&self, values: &[f64], x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|v| *v = 0.0);
        for c in 0..self.n {
            let xc = x[c];
            let mut acc = 0.0;
            let range = self.col_ptr[c]..self.col_ptr[c + 1];
            for (&r, &v) in self.row_idx[range.clone()].iter().zip(&values[range]) {
                if r == c {
                    acc += v * xc;
                } else {
                    y[r] += v * xc;
                    acc += v * x[r];
                }
            }
            y[c] += acc;
        }
    }
}

/// When to factorize and how far to iterate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpdSolverOptions {
    /// Largest Cholesky factor (number of values) for the direct back end; above it, CG.
    /// 0 forces CG. Default 40 M values (320 MB).
    pub max_factor_entries: usize,
    /// CG stops when `‖r‖ ≤ tolerance · ‖b‖`.
    pub cg_tolerance: f64,
    pub cg_max_iterations: usize,
}

impl Default for SpdSolverOptions {
    fn default() -> Self {
        Self { max_factor_entries: 40_000_000, cg_tolerance: 1e-12, cg_max_iterations: 5_000 }
    }
}

enum Backend {
    Direct { symbolic: Box<SymbolicCholesky<usize>>, l_values: Vec<f64>, factored: bool },
    Iterative { values: Vec<f64>, diag_inv: Vec<f64> },
}

/// A reusable SPD solver for one [`SpdPattern`].
pub struct SpdSolver {
    pattern: SpdPattern,
    backend: Backend,
    options: SpdSolverOptions,
}

impl std::fmt::Debug for SpdSolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SpdSolver").field("n", &self.pattern.n).field("direct", &self.is_direct()).finish()
    }
}

fn par() -> Par {
    if rayon::current_num_threads() > 1 {
        Par::rayon(0)
    } else {
        Par::Seq
    }
}

impl SpdSolver {
    /// Analyses the pattern (AMD ordering + symbolic Cholesky) and picks the back end.
    pub fn new(pattern: SpdPattern, options: SpdSolverOptions) -> Result<Self, EstimatorError> {
        let n = pattern.n;
        let backend = if options.max_factor_entries == 0 || n == 0 {
            Backend::Iterative { values: Vec::new(), diag_inv: vec![0.0; n] }
        } else {
            let sym = SymbolicSparseColMatRef::new_checked(n, n, &pattern.col_ptr, None, &pattern.row_idx);
            let symbolic = factorize_symbolic_cholesky(
                sym,
                Side::Lower,
                SymmetricOrdering::Amd,
                CholeskySymbolicParams::default(),
            )
            .map_err(|e| EstimatorError::Solver(format!("symbolic Cholesky of a {n}×{n} system: {e:?}")))?;
            if symbolic.len_val() <= options.max_factor_entries {
                let len = symbolic.len_val();
                Backend::Direct { symbolic: Box::new(symbolic), l_values: vec![0.0; len], factored: false }
            } else {
                tracing::debug!("sparse SPD {n}×{n}: factor would hold {} values, using CG", symbolic.len_val());
                Backend::Iterative { values: Vec::new(), diag_inv: vec![0.0; n] }
            }
        };
        Ok(Self { pattern, backend, options })
    }

    pub fn pattern(&self) -> &SpdPattern {
        &self.pattern
    }

    pub fn is_direct(&self) -> bool {
        matches!(self.backend, Backend::Direct { .. })
    }

    /// Number of values of the Cholesky factor (0 for the iterative back end).
    pub fn factor_entries(&self) -> usize {
        match &self.backend {
            Backend::Direct { l_values, .. } => l_values.len(),
            Backend::Iterative { .. } => 0,
        }
    }

    /// Sets the matrix (lower-triangle values in pattern order) and factorizes it (direct) or
    /// stores it with its Jacobi preconditioner (CG).
    pub fn factorize(&mut self, values: &[f64]) -> Result<(), EstimatorError> {
        let n = self.pattern.n;
        if values.len() != self.pattern.nnz() {
            return Err(EstimatorError::Solver(format!(
                "{} values for a pattern of {}",
                values.len(),
                self.pattern.nnz()
            )));
        }
        if let Some(k) = values.iter().position(|v| !v.is_finite()) {
            return Err(EstimatorError::Solver(format!("non-finite matrix entry {k}")));
        }
        match &mut self.backend {
            Backend::Direct { symbolic, l_values, factored } => {
                *factored = false;
                let sym =
                    SymbolicSparseColMatRef::new_checked(n, n, &self.pattern.col_ptr, None, &self.pattern.row_idx);
                let a = SparseColMatRef::new(sym, values);
                let par = par();
                let mut mem =
                    MemBuffer::try_new(symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()))
                        .map_err(|_| EstimatorError::Solver("out of memory for the Cholesky workspace".into()))?;
                symbolic
                    .factorize_numeric_llt(
                        l_values,
                        a,
                        Side::Lower,
                        LltRegularization::default(),
                        par,
                        MemStack::new(&mut mem),
                        Default::default(),
                    )
                    .map_err(|e| EstimatorError::Solver(format!("sparse Cholesky of a {n}×{n} system: {e:?}")))?;
                *factored = true;
                Ok(())
            }
            Backend::Iterative { values: stored, diag_inv } => {
                stored.clear();
                stored.extend_from_slice(values);
                for (i, d) in diag_inv.iter_mut().enumerate() {
                    let v = values[self.pattern.col_ptr[i]];
                    if v <= 0.0 {
                        return Err(EstimatorError::Solver(format!("non-positive diagonal {v} at {i}")));
                    }
                    *d = 1.0 / v;
                }
                Ok(())
            }
        }
    }

    /// Solves `A X = B` in place for `B` stored column-major with `ncols` columns.
    pub fn solve_in_place(&self, rhs: &mut [f64], ncols: usize) -> Result<(), EstimatorError> {
        let n = self.pattern.n;
        if rhs.len() != n * ncols {
            return Err(EstimatorError::Solver(format!("right-hand side of length {} for {n}×{ncols}", rhs.len())));
        }
        if n == 0 {
            return Ok(());
        }
        match &self.backend {
            Backend::Direct { symbolic, l_values, factored } => {
                if !factored {
                    return Err(EstimatorError::Solver("solve before a successful factorization".into()));
                }
                let llt = LltRef::new(symbolic, l_values);
                let mut mem = MemBuffer::try_new(symbolic.solve_in_place_scratch::<f64>(ncols, Par::Seq))
                    .map_err(|_| EstimatorError::Solver("out of memory for the solve workspace".into()))?;
                let b = MatMut::from_column_major_slice_mut(rhs, n, ncols);
                llt.solve_in_place_with_conj(Conj::No, b, Par::Seq, MemStack::new(&mut mem));
                Ok(())
            }
            Backend::Iterative { values, diag_inv } => {
                for col in rhs.chunks_mut(n) {
                    let b = col.to_vec();
                    self.pcg(values, diag_inv, &b, col)?;
                }
                Ok(())
            }
        }
    }

    /// Jacobi-preconditioned CG from `x = 0`; the solution is written to `x`.
    fn pcg(&self, values: &[f64], diag_inv: &[f64], b: &[f64], x: &mut [f64]) -> Result<(), EstimatorError> {
        let n = b.len();
        let b_norm = b.iter().map(|v| v * v).sum::<f64>().sqrt();
        x.iter_mut().for_each(|v| *v = 0.0);
        if b_norm == 0.0 {
            return Ok(());
        }
        let mut r = b.to_vec();
        let mut z: Vec<f64> = r.iter().zip(diag_inv).map(|(a, d)| a * d).collect();
        let mut p = z.clone();
        let mut ap = vec![0.0; n];
        let mut rz: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
        let tol = self.options.cg_tolerance * b_norm;
        for _ in 0..self.options.cg_max_iterations {
            self.pattern.mul(values, &p, &mut ap);
            let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
            if pap <= 0.0 || !pap.is_finite() {
                return Err(EstimatorError::Solver(format!("CG: matrix not positive definite (pᵀAp = {pap})")));
            }
            let alpha = rz / pap;
            let mut r_norm2 = 0.0;
            for i in 0..n {
                x[i] += alpha * p[i];
                r[i] -= alpha * ap[i];
                r_norm2 += r[i] * r[i];
            }
            if r_norm2.sqrt() <= tol {
                return Ok(());
            }
            for i in 0..n {
                z[i] = r[i] * diag_inv[i];
            }
            let rz_new: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                p[i] = z[i] + beta * p[i];
            }
        }
        // Not converged to the tolerance: the iterate is still a descent direction for the
        // outer (re-weighted) iteration; report it in the log only.
        tracing::debug!("CG did not reach tolerance in {} iterations", self.options.cg_max_iterations);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A path-graph Laplacian plus identity: solve and check the residual with both back ends.
    #[test]
    fn direct_and_cg_agree() {
        let n = 50;
        let pattern = SpdPattern::new(n, (1..n).map(|i| (i, i - 1)).chain([(n - 1, 0)]));
        let mut values = vec![0.0; pattern.nnz()];
        for i in 0..n {
            let j = (i + 1) % n;
            values[pattern.diag_slot(i)] += 1.0 + 1.0;
            values[pattern.diag_slot(j)] += 1.0;
            values[pattern.slot(i, j).unwrap()] -= 1.0;
        }
        let b: Vec<f64> = (0..2 * n).map(|i| ((i * 7) % 11) as f64 - 5.0).collect();
        for max in [usize::MAX, 0] {
            let mut s =
                SpdSolver::new(pattern.clone(), SpdSolverOptions { max_factor_entries: max, ..Default::default() })
                    .unwrap();
            assert_eq!(s.is_direct(), max != 0);
            s.factorize(&values).unwrap();
            let mut x = b.clone();
            s.solve_in_place(&mut x, 2).unwrap();
            for c in 0..2 {
                let mut y = vec![0.0; n];
                pattern.mul(&values, &x[c * n..(c + 1) * n], &mut y);
                let err = y.iter().zip(&b[c * n..(c + 1) * n]).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                assert!(err < 1e-9, "back end max={max}: residual {err}");
            }
        }
    }

    #[test]
    fn indefinite_matrix_is_an_error() {
        let pattern = SpdPattern::new(2, [(1, 0)]);
        let values = vec![1.0, 2.0, 1.0]; // [[1,2],[2,1]] is indefinite
        let mut s = SpdSolver::new(pattern, SpdSolverOptions::default()).unwrap();
        assert!(s.factorize(&values).is_err());
        let mut x = vec![1.0, 1.0];
        assert!(s.solve_in_place(&mut x, 1).is_err());
    }
}
