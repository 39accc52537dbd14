//! The damped Gauss–Newton system and its solution by the Schur complement.
//!
//! With the (loss-corrected, Jacobi-scaled) Jacobian `J = [J_F J_E]`, residuals `f` and the LM
//! diagonal `D`, the step `y` solves `(JᵀJ + D²) y = −Jᵀ f`. Writing
//! `JᵀJ = [[U, W], [Wᵀ, V]]` (`U` reduced blocks × reduced blocks, `V` block diagonal over the
//! eliminated blocks), `g_F = J_Fᵀ f`, `g_E = J_Eᵀ f`:
//!
//! * reduced camera system `S y_F = b` with `S = U + D_F² − W (V + D_E²)⁻¹ Wᵀ` and
//!   `b = −g_F + W (V + D_E²)⁻¹ g_E`;
//! * back substitution `y_E = (V + D_E²)⁻¹ (−g_E − Wᵀ y_F)`.
//!
//! `V`, `W`, `U`, `g` are computed once per Jacobian evaluation (`Linearization`); each LM
//! solve (the radius changes after a rejected step) only adds the damping, inverts the 3×3
//! point blocks and forms or applies `S`. `S` is solved by
//!
//! * [`LinearSolverKind::DenseSchur`]: dense `S`, faer's blocked dense Cholesky (`LLᵀ`);
//! * [`LinearSolverKind::SparseSchur`]: block-sparse `S`, faer's sparse Cholesky with AMD
//!   ordering (supernodal when faer's heuristic picks it — it does for reduced camera
//!   systems), symbolic factorization once per solve call, numeric per iteration;
//! * [`LinearSolverKind::IterativeSchur`]: `S` never formed; preconditioned conjugate
//!   gradients on the implicit `S x = U x + D_F² x − W (V + D_E²)⁻¹ (Wᵀ x)` with the
//!   Schur-Jacobi preconditioner (the block diagonal of `S`), stopped by Ceres' quadratic-model
//!   rule `i (Q_i − Q_{i−1}) / Q_i < η` (Nash & Sofer) or after `max_iterations`.
//!
//! All passes run in parallel with rayon: over eliminated blocks (their rows of `V`, `W`,
//! back substitution) and over rows of `S` (each row owned by one thread), so no locks are
//! needed and no per-element allocation happens.
//!
//! Two structural optimizations:
//!
//! * **Super-blocks**: consecutive reduced blocks that appear in exactly the same residual
//!   blocks (in BA: a pose and the intrinsics of a camera used by that image only) form one
//!   block of `S` (fewer, larger blocks; the linear algebra is unchanged).
//! * **GEMM elimination** (dense solver, dense-enough tracks): with `(V_e + D_e²)⁻¹ = F_e F_eᵀ`,
//!   `W V⁻¹ Wᵀ = Z Zᵀ` for `Z = [W_e F_e]_e`; `S` is updated by one triangular GEMM per chunk of
//!   points instead of block by block
//!   ([`SolverOptions::dense_gemm_min_density`](super::lm::SolverOptions::dense_gemm_min_density)).

#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)] // index-heavy numeric kernels; `!(x > 0)` also rejects NaN

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par, Side};
use rayon::prelude::*;

use super::program::{Program, Role, NONE};

/// How the reduced camera system is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinearSolverKind {
    DenseSchur,
    SparseSchur,
    IterativeSchur,
}

impl LinearSolverKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::DenseSchur => "dense_schur",
            Self::SparseSchur => "sparse_schur",
            Self::IterativeSchur => "iterative_schur",
        }
    }
}

/// A raw pointer that may be shared between threads writing *disjoint* ranges.
#[derive(Clone, Copy)]
struct SyncPtr<T = f64>(*mut T);
unsafe impl<T> Send for SyncPtr<T> {}
unsafe impl<T> Sync for SyncPtr<T> {}
impl<T> SyncPtr<T> {
    /// # Safety
    /// `off..off + len` must be in bounds and not accessed by any other thread meanwhile.
    #[inline]
    #[allow(clippy::mut_from_ref)]
    unsafe fn slice(&self, off: usize, len: usize) -> &mut [T] {
        std::slice::from_raw_parts_mut(self.0.add(off), len)
    }
}

/// The incidence structure of the Schur complement (computed once per problem).
pub(crate) struct SchurStructure {
    pub e_dim: Vec<usize>,
    /// Offset of each E block inside the E part of the free vector (i.e. free_offset − n_f).
    pub e_off: Vec<usize>,
    pub v_off: Vec<usize>,
    pub v_len: usize,
    pub n_e_free: usize,
    /// Per reduced (super-)block: free size and offset.
    pub f_dim: Vec<usize>,
    pub f_off: Vec<usize>,
    pub n_f: usize,
    /// Per F block of the program: its free size and offset, its super-block and its
    /// coordinate offset inside the super-block.
    fb_dim: Vec<usize>,
    fb_off: Vec<usize>,
    sup: Vec<usize>,
    inner: Vec<usize>,
    /// E block → (residual, slot) incidences.
    e_res_ptr: Vec<usize>,
    e_res: Vec<(usize, usize)>,
    /// E block → (F block, W offset) pairs, sorted by F block.
    e_pair_ptr: Vec<usize>,
    pair_f: Vec<usize>,
    pair_w: Vec<usize>,
    pub w_len: usize,
    /// Global slot → pair index (for F slots of residuals with an E block).
    slot_pair: Vec<usize>,
    /// F block → (E block, pair) incidences.
    f_e_ptr: Vec<usize>,
    f_e: Vec<(usize, usize)>,
    /// U (both triangles): per F row, sorted (column F block, offset).
    u_ptr: Vec<usize>,
    u_col: Vec<usize>,
    u_off: Vec<usize>,
    pub u_len: usize,
    /// Offset of each F block's diagonal U block.
    u_diag_off: Vec<usize>,
    /// Per residual block: U offsets of the ordered pairs of its F slots.
    res_upair_start: Vec<usize>,
    upair: Vec<usize>,
    /// Linearization work: ranges of E blocks, then ranges of residual blocks without one.
    work: Vec<Work>,
    plain_res: Vec<usize>,
}

enum Work {
    E(std::ops::Range<usize>),
    Plain(std::ops::Range<usize>),
}

impl SchurStructure {
    pub fn new(p: &Program) -> Self {
        let ne = p.e_blocks.len();
        let e_dim: Vec<usize> = p.e_blocks.iter().map(|&b| p.free_size[b]).collect();
        let e_off: Vec<usize> = p.e_blocks.iter().map(|&b| p.free_offset[b] - p.n_f).collect();
        let mut v_off = Vec::with_capacity(ne + 1);
        let mut v_len = 0;
        for &d in &e_dim {
            v_off.push(v_len);
            v_len += d * d;
        }
        v_off.push(v_len);
        let fb_dim: Vec<usize> = p.f_blocks.iter().map(|&b| p.free_size[b]).collect();
        let fb_off: Vec<usize> = p.f_blocks.iter().map(|&b| p.free_offset[b]).collect();
        let nr = p.num_residual_blocks();

        // Super-blocks: consecutive F blocks with the same residual blocks (e.g. a pose and
        // the intrinsics of a camera used by that image only) are handled as one block of the
        // reduced system (fewer, larger blocks: less overhead in forming S).
        let nfb0 = fb_dim.len();
        let mut incidence: Vec<Vec<usize>> = vec![Vec::new(); nfb0];
        for r in 0..nr {
            for s in p.slot_start[r]..p.slot_start[r + 1] {
                if let Role::F(f) = p.slots[s].role {
                    incidence[f].push(r);
                }
            }
        }
        let mut sup = vec![0usize; nfb0];
        let mut inner = vec![0usize; nfb0];
        let mut f_dim: Vec<usize> = Vec::new();
        let mut f_off: Vec<usize> = Vec::new();
        for f in 0..nfb0 {
            let merge = f > 0
                && !incidence[f].is_empty()
                && incidence[f] == incidence[f - 1]
                && f_dim.last().is_some_and(|&d| d + fb_dim[f] <= MAX_SUPER_BLOCK);
            if merge {
                let last = f_dim.len() - 1;
                sup[f] = last;
                inner[f] = f_dim[last];
                f_dim[last] += fb_dim[f];
            } else {
                sup[f] = f_dim.len();
                inner[f] = 0;
                f_dim.push(fb_dim[f]);
                f_off.push(fb_off[f]);
            }
        }
        drop(incidence);
        let nfb = f_dim.len();

        // Incidence lists.
        let mut e_count = vec![0usize; ne + 1];
        let mut f_count = vec![0usize; nfb + 1];
        for r in 0..nr {
            for s in p.slot_start[r]..p.slot_start[r + 1] {
                match p.slots[s].role {
                    Role::E(e) => e_count[e] += 1,
                    Role::F(f) => f_count[sup[f]] += 1,
                    Role::Constant => {}
                }
            }
        }
        let e_res_ptr = prefix(&e_count);
        let f_res_ptr = prefix(&f_count);
        let mut e_res = vec![(0, 0); e_res_ptr[ne]];
        let mut f_res = vec![(0, 0); f_res_ptr[nfb]];
        let mut e_fill = e_res_ptr.clone();
        let mut f_fill = f_res_ptr.clone();
        for r in 0..nr {
            for s in p.slot_start[r]..p.slot_start[r + 1] {
                match p.slots[s].role {
                    Role::E(e) => {
                        e_res[e_fill[e]] = (r, s);
                        e_fill[e] += 1;
                    }
                    Role::F(f) => {
                        let f = sup[f];
                        f_res[f_fill[f]] = (r, s);
                        f_fill[f] += 1;
                    }
                    Role::Constant => {}
                }
            }
        }

        // E–F pairs.
        let mut e_pair_ptr = Vec::with_capacity(ne + 1);
        let mut pair_f = Vec::new();
        let mut pair_w = Vec::new();
        let mut w_len = 0;
        let mut slot_pair = vec![NONE; p.slots.len()];
        let mut mark = vec![NONE; nfb];
        // Appends to `out` each F super-block touched by `residuals` not yet marked with `key`.
        let push_distinct_f_blocks =
            |residuals: &[(usize, usize)], key: usize, mark: &mut [usize], out: &mut Vec<usize>| {
                for &(r, _) in residuals {
                    for s in p.slot_start[r]..p.slot_start[r + 1] {
                        if let Role::F(f) = p.slots[s].role {
                            let f = sup[f];
                            if mark[f] != key {
                                mark[f] = key;
                                out.push(f);
                            }
                        }
                    }
                }
            };
        for e in 0..ne {
            e_pair_ptr.push(pair_f.len());
            let start = pair_f.len();
            push_distinct_f_blocks(&e_res[e_res_ptr[e]..e_res_ptr[e + 1]], e, &mut mark, &mut pair_f);
            pair_f[start..].sort_unstable();
            for &f in &pair_f[start..] {
                pair_w.push(w_len);
                w_len += f_dim[f] * e_dim[e];
            }
            for &(r, _) in &e_res[e_res_ptr[e]..e_res_ptr[e + 1]] {
                for s in p.slot_start[r]..p.slot_start[r + 1] {
                    if let Role::F(f) = p.slots[s].role {
                        let f = sup[f];
                        let k = start + pair_f[start..].binary_search(&f).unwrap_or(0);
                        slot_pair[s] = k;
                    }
                }
            }
        }
        e_pair_ptr.push(pair_f.len());
        let mut fe_count = vec![0usize; nfb + 1];
        for &f in &pair_f {
            fe_count[f] += 1;
        }
        let f_e_ptr = prefix(&fe_count);
        let mut f_e = vec![(0, 0); f_e_ptr[nfb]];
        let mut fill = f_e_ptr.clone();
        for e in 0..ne {
            for k in e_pair_ptr[e]..e_pair_ptr[e + 1] {
                let f = pair_f[k];
                f_e[fill[f]] = (e, k);
                fill[f] += 1;
            }
        }

        // U structure: F blocks co-occurring in a residual (both triangles, with the diagonal).
        let mut u_ptr = Vec::with_capacity(nfb + 1);
        let mut u_col = Vec::new();
        let mut u_off = Vec::new();
        let mut u_len = 0;
        let mut mark = vec![NONE; nfb];
        for f in 0..nfb {
            u_ptr.push(u_col.len());
            let start = u_col.len();
            mark[f] = f;
            u_col.push(f);
            push_distinct_f_blocks(&f_res[f_res_ptr[f]..f_res_ptr[f + 1]], f, &mut mark, &mut u_col);
            u_col[start..].sort_unstable();
            for &f2 in &u_col[start..] {
                u_off.push(u_len);
                u_len += f_dim[f] * f_dim[f2];
            }
        }
        u_ptr.push(u_col.len());
        let u_diag_off: Vec<usize> = (0..nfb)
            .map(|f| {
                let k = u_ptr[f] + u_col[u_ptr[f]..u_ptr[f + 1]].binary_search(&f).unwrap_or(0);
                u_off[k]
            })
            .collect();
        let mut res_upair_start = Vec::with_capacity(nr + 1);
        let mut upair = Vec::new();
        for r in 0..nr {
            res_upair_start.push(upair.len());
            for s1 in p.slot_start[r]..p.slot_start[r + 1] {
                let Role::F(f1) = p.slots[s1].role else { continue };
                let f1 = sup[f1];
                for s2 in p.slot_start[r]..p.slot_start[r + 1] {
                    let Role::F(f2) = p.slots[s2].role else { continue };
                    let f2 = sup[f2];
                    let k = u_ptr[f1] + u_col[u_ptr[f1]..u_ptr[f1 + 1]].binary_search(&f2).unwrap_or(0);
                    upair.push(u_off[k]);
                }
            }
        }
        res_upair_start.push(upair.len());
        // Balanced work chunks (a few per thread; each holds a private U accumulator).
        let n_chunks = (4 * rayon::current_num_threads()).max(1);
        let mut work = Vec::new();
        let total_e: usize = e_res_ptr[ne];
        let target = total_e.div_ceil(n_chunks).max(1);
        let mut start = 0;
        while start < ne {
            let mut end = start;
            while end < ne && e_res_ptr[end] - e_res_ptr[start] < target {
                end += 1;
            }
            work.push(Work::E(start..end));
            start = end;
        }
        let plain_res: Vec<usize> = p.order.iter().copied().filter(|&r| p.res_e_slot[r] == NONE).collect();
        let target = plain_res.len().div_ceil(n_chunks).max(1);
        let mut start = 0;
        while start < plain_res.len() {
            let end = (start + target).min(plain_res.len());
            work.push(Work::Plain(start..end));
            start = end;
        }

        Self {
            e_dim,
            e_off,
            v_off,
            v_len,
            n_e_free: p.n_free - p.n_f,
            f_dim,
            f_off,
            n_f: p.n_f,
            fb_dim,
            fb_off,
            sup,
            inner,
            e_res_ptr,
            e_res,
            e_pair_ptr,
            pair_f,
            pair_w,
            w_len,
            slot_pair,
            f_e_ptr,
            f_e,
            u_ptr,
            u_col,
            u_off,
            u_len,
            u_diag_off,
            res_upair_start,
            upair,
            work,
            plain_res,
        }
    }

    pub fn num_f_blocks(&self) -> usize {
        self.f_dim.len()
    }

    pub fn num_e_blocks(&self) -> usize {
        self.e_dim.len()
    }
}

fn prefix(counts: &[usize]) -> Vec<usize> {
    let mut out = Vec::with_capacity(counts.len());
    let mut acc = 0;
    for &c in &counts[..counts.len() - 1] {
        out.push(acc);
        acc += c;
    }
    out.push(acc);
    out
}

/// `JᵀJ` blocks and the gradient at one linearization point.
pub(crate) struct Linearization {
    pub v0: Vec<f64>,
    pub w: Vec<f64>,
    pub u0: Vec<f64>,
    /// Gradient `Jᵀ f` over all free coordinates (F part, then E part).
    pub g: Vec<f64>,
    /// Diagonal of `JᵀJ` (squared column norms of `J`) over all free coordinates.
    pub diag: Vec<f64>,
}

impl Linearization {
    pub fn new(st: &SchurStructure) -> Self {
        let n = st.n_f + st.n_e_free;
        Self {
            v0: vec![0.0; st.v_len],
            w: vec![0.0; st.w_len],
            u0: vec![0.0; st.u_len],
            g: vec![0.0; n],
            diag: vec![0.0; n],
        }
    }

    /// Accumulates `V`, `W`, `U`, `g` and `diag` from the Jacobian and residuals in one
    /// streaming pass over the residual blocks (grouped by eliminated block); `U` and `g_F`
    /// go to per-chunk accumulators that are summed at the end.
    pub fn compute(&mut self, st: &SchurStructure, p: &Program, jac: &[f64], res: &[f64]) {
        let n_f = st.n_f;
        let (gf, ge) = self.g.split_at_mut(n_f);
        let (df, de) = self.diag.split_at_mut(n_f);
        let vp = SyncPtr(self.v0.as_mut_ptr());
        let wp = SyncPtr(self.w.as_mut_ptr());
        let gep = SyncPtr(ge.as_mut_ptr());
        let dep = SyncPtr(de.as_mut_ptr());
        let f_contrib = |r: usize, u: &mut [f64], g: &mut [f64]| {
            let m = p.res_m[r];
            let fr = &res[p.res_range(r)];
            let mut k = st.res_upair_start[r];
            for s1 in p.slot_start[r]..p.slot_start[r + 1] {
                let Role::F(f1) = p.slots[s1].role else { continue };
                let d1 = st.fb_dim[f1];
                let i1 = st.inner[f1];
                let j1 = &jac[p.slots[s1].jac_offset..p.slots[s1].jac_offset + m * d1];
                let go = st.fb_off[f1];
                for i in 0..m {
                    for a in 0..d1 {
                        g[go + a] += j1[i * d1 + a] * fr[i];
                    }
                }
                for s2 in p.slot_start[r]..p.slot_start[r + 1] {
                    let Role::F(f2) = p.slots[s2].role else { continue };
                    let d2 = st.fb_dim[f2];
                    let i2 = st.inner[f2];
                    let ld = st.f_dim[st.sup[f2]];
                    let off = st.upair[k];
                    k += 1;
                    let j2 = &jac[p.slots[s2].jac_offset..p.slots[s2].jac_offset + m * d2];
                    let blk = &mut u[off..off + st.f_dim[st.sup[f1]] * ld];
                    for i in 0..m {
                        let r1 = &j1[i * d1..(i + 1) * d1];
                        let r2 = &j2[i * d2..(i + 1) * d2];
                        for a in 0..d1 {
                            let x = r1[a];
                            let row = &mut blk[(i1 + a) * ld + i2..(i1 + a) * ld + i2 + d2];
                            for (o, &y) in row.iter_mut().zip(r2) {
                                *o += x * y;
                            }
                        }
                    }
                }
            }
        };
        let accs: Vec<(Vec<f64>, Vec<f64>)> = st
            .work
            .par_iter()
            .map(|w| {
                let mut u = vec![0.0; st.u_len];
                let mut g = vec![0.0; n_f];
                match w {
                    Work::Plain(range) => {
                        for &r in &st.plain_res[range.clone()] {
                            f_contrib(r, &mut u, &mut g);
                        }
                    }
                    Work::E(range) => {
                        for e in range.clone() {
                            let d = st.e_dim[e];
                            // SAFETY: block e owns v0[v_off[e]..], ge/de[e_off[e]..] and its
                            // pairs' W ranges; chunks hold disjoint E blocks.
                            let v = unsafe { vp.slice(st.v_off[e], d * d) };
                            let ge_ = unsafe { gep.slice(st.e_off[e], d) };
                            let dg = unsafe { dep.slice(st.e_off[e], d) };
                            v.iter_mut().for_each(|x| *x = 0.0);
                            ge_.iter_mut().for_each(|x| *x = 0.0);
                            let p0 = st.e_pair_ptr[e];
                            let p1 = st.e_pair_ptr[e + 1];
                            if p1 > p0 {
                                let w0 = st.pair_w[p0];
                                let w1 = if p1 < st.pair_w.len() { st.pair_w[p1] } else { st.w_len };
                                unsafe { wp.slice(w0, w1 - w0) }.iter_mut().for_each(|x| *x = 0.0);
                            }
                            for &(r, se) in &st.e_res[st.e_res_ptr[e]..st.e_res_ptr[e + 1]] {
                                let m = p.res_m[r];
                                let fr = &res[p.res_range(r)];
                                let je = &jac[p.slots[se].jac_offset..p.slots[se].jac_offset + m * d];
                                for i in 0..m {
                                    let row = &je[i * d..(i + 1) * d];
                                    for a in 0..d {
                                        ge_[a] += row[a] * fr[i];
                                        for b in 0..d {
                                            v[a * d + b] += row[a] * row[b];
                                        }
                                    }
                                }
                                for s in p.slot_start[r]..p.slot_start[r + 1] {
                                    let Role::F(f) = p.slots[s].role else { continue };
                                    let df_ = st.fb_dim[f];
                                    let k = st.slot_pair[s];
                                    let inn = st.inner[f];
                                    let w = unsafe { wp.slice(st.pair_w[k] + inn * d, df_ * d) };
                                    let jf = &jac[p.slots[s].jac_offset..p.slots[s].jac_offset + m * df_];
                                    for i in 0..m {
                                        let rf = &jf[i * df_..(i + 1) * df_];
                                        let re = &je[i * d..(i + 1) * d];
                                        if d == 3 {
                                            for a in 0..df_ {
                                                let x = rf[a];
                                                w[a * 3] += x * re[0];
                                                w[a * 3 + 1] += x * re[1];
                                                w[a * 3 + 2] += x * re[2];
                                            }
                                        } else {
                                            for a in 0..df_ {
                                                let x = rf[a];
                                                for b in 0..d {
                                                    w[a * d + b] += x * re[b];
                                                }
                                            }
                                        }
                                    }
                                }
                                f_contrib(r, &mut u, &mut g);
                            }
                            for a in 0..d {
                                dg[a] = v[a * d + a];
                            }
                        }
                    }
                }
                (u, g)
            })
            .collect();
        // Sum the accumulators.
        const SEG: usize = 4096;
        self.u0.par_chunks_mut(SEG).enumerate().for_each(|(k, out)| {
            out.iter_mut().for_each(|v| *v = 0.0);
            let len = out.len();
            for (u, _) in &accs {
                for (o, &x) in out.iter_mut().zip(&u[k * SEG..k * SEG + len]) {
                    *o += x;
                }
            }
        });
        gf.iter_mut().for_each(|v| *v = 0.0);
        for (_, g) in &accs {
            for (o, &x) in gf.iter_mut().zip(g) {
                *o += x;
            }
        }
        for f in 0..st.num_f_blocks() {
            let d = st.f_dim[f];
            let off = st.u_diag_off[f];
            for a in 0..d {
                df[st.f_off[f] + a] = self.u0[off + a * d + a];
            }
        }
    }
}

/// In-place Cholesky `A = L Lᵀ` of a row-major `n × n` matrix (lower triangle used and
/// overwritten with `L`). Returns false if `A` is not numerically positive definite.
#[inline]
fn cholesky_in_place_small(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d > 0.0) || !d.is_finite() {
            return false;
        }
        let l = d.sqrt();
        a[j * n + j] = l;
        let inv = 1.0 / l;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s * inv;
        }
    }
    true
}

/// Solves `L Lᵀ x = b` in place with the factor from [`cholesky_in_place_small`].
#[inline]
fn cholesky_solve_small(l: &[f64], n: usize, x: &mut [f64]) {
    for i in 0..n {
        let mut s = x[i];
        for k in 0..i {
            s -= l[i * n + k] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = x[i];
        for k in i + 1..n {
            s -= l[k * n + i] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
}

/// Inverse of a small SPD matrix (row-major), through its Cholesky factor.
#[inline]
fn spd_inverse_small(a: &[f64], n: usize, out: &mut [f64]) -> bool {
    let mut l = [0.0f64; 36];
    debug_assert!(n <= 6);
    l[..n * n].copy_from_slice(&a[..n * n]);
    if !cholesky_in_place_small(&mut l[..n * n], n) {
        return false;
    }
    for c in 0..n {
        let mut col = [0.0f64; 6];
        col[c] = 1.0;
        cholesky_solve_small(&l[..n * n], n, &mut col[..n]);
        for r in 0..n {
            out[r * n + c] = col[r];
        }
    }
    true
}

/// Like [`spd_inverse_small`], also writing `F = L⁻ᵀ` (row-major, upper triangular) where
/// `A = L Lᵀ`, so that `A⁻¹ = F Fᵀ`.
#[inline]
fn spd_inverse_and_factor_small(a: &[f64], n: usize, out: &mut [f64], fac: &mut [f64]) -> bool {
    let mut l = [0.0f64; 36];
    l[..n * n].copy_from_slice(&a[..n * n]);
    if !cholesky_in_place_small(&mut l[..n * n], n) {
        return false;
    }
    // Linv (lower) by forward substitution on the identity.
    let mut li = [0.0f64; 36];
    for c in 0..n {
        for i in c..n {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                s -= l[i * n + k] * li[k * n + c];
            }
            li[i * n + c] = s / l[i * n + i];
        }
    }
    for a_ in 0..n {
        for b in 0..n {
            fac[a_ * n + b] = li[b * n + a_];
            let mut s = 0.0;
            for k in a_.max(b)..n {
                s += li[k * n + a_] * li[k * n + b];
            }
            out[a_ * n + b] = s;
        }
    }
    true
}

/// Largest eliminated block the solver supports (points have 3).
pub const MAX_ELIMINATED_SIZE: usize = 6;

/// Largest super-block of the reduced system (see [`SchurStructure::new`]).
const MAX_SUPER_BLOCK: usize = 16;

/// Size of one `Z` chunk (doubles).
const GEMM_Z_DOUBLES: usize = 1 << 22;

/// Why a linear solve failed (the LM step is then invalid, like Ceres' linear-solver failure).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum SolveFailure {
    NotPositiveDefinite,
    NonFinite,
}

/// Iterative-refinement steps before the mixed-precision solve gives up (then f64 decides).
const MIXED_PRECISION_MAX_STEPS: usize = 10;
/// Relative residual `‖b − S x‖ / ‖b‖` at which a mixed-precision solution is accepted: the
/// f64 factorization reaches ~1e-13 here; LM needs far less (Ceres' inexact steps use 0.1).
const MIXED_PRECISION_TOLERANCE: f64 = 1e-10;

/// Unknowns of the reduced camera system below which faer's dense kernels run on the calling
/// thread: for a few dozen cameras a parallel GEMM or Cholesky spends more time in its barrier
/// than in arithmetic (entry-P10, 10 images: 28 % of the BA in `spindle` barrier waits), and
/// the surrounding per-point work is already parallel over rayon.
const DENSE_PARALLEL_MIN_UNKNOWNS: usize = 512;

/// faer's parallelism for a dense kernel on an `n`-unknown reduced system.
fn dense_par(n: usize) -> Par {
    if n >= DENSE_PARALLEL_MIN_UNKNOWNS {
        Par::rayon(0)
    } else {
        Par::Seq
    }
}

/// Cholesky `S = L Lᵀ` in place (f64 or f32), `S` given by its lower triangle in a row-major
/// `n × n` buffer. That buffer is the upper triangle of a column-major matrix; its transpose
/// view holds S's lower triangle, which faer factors in place. False if `S` is not positive
/// definite.
fn factor_lower_rows_in_place<T: faer::traits::RealField>(buf: &mut [T], n: usize, mem: &mut MemBuffer) -> bool {
    let a = MatMut::from_column_major_slice_mut(buf, n, n).transpose_mut();
    faer::linalg::cholesky::llt::factor::cholesky_in_place(
        a,
        LltRegularization::default(),
        dense_par(n),
        MemStack::new(mem),
        Default::default(),
    )
    .is_ok()
}

/// `x ← (L Lᵀ)⁻¹ x` with the factor of [`factor_lower_rows_in_place`].
fn solve_with_lower_rows<T: faer::traits::RealField>(buf: &[T], n: usize, x: &mut [T]) {
    let l = faer::MatRef::from_column_major_slice(buf, n, n).transpose();
    let mut x = MatMut::from_column_major_slice_mut(x, n, 1);
    let par = dense_par(n);
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(l, x.as_mut(), par);
    faer::linalg::triangular_solve::solve_upper_triangular_in_place(l.transpose(), x.as_mut(), par);
}

/// Mixed-precision solve of the dense reduced system `S x = b` (Higham, "Accuracy and Stability
/// of Numerical Algorithms", §12.1, iterative refinement): each block row of `S` is assembled in
/// f64 and stored rounded to f32, `S ≈ L Lᵀ` is factored there (half the memory and memory
/// traffic, twice the SIMD width of f64), then `x ← x + (L Lᵀ)⁻¹ (b − S x)` with the residual
/// in f64 from the implicit product `S x = (U + D²) x − W (V + D²)⁻¹ Wᵀ x` (no f64 copy of `S`)
/// until `‖b − S x‖ ≤ 10⁻¹⁰ ‖b‖`. Each step gains a factor ≈ κ(S)·2⁻²⁴; with Jacobi scaling a
/// few steps reach f64 accuracy, and a matrix too ill-conditioned for that is left to the f64
/// factorization.
struct MixedPrecision {
    /// `S`, then `L` (f32): row-major lower triangle of an `n × n` buffer.
    factor: Vec<f32>,
    mem: MemBuffer,
    r32: Vec<f32>,
    residual: Vec<f64>,
    sx: Vec<f64>,
    t_e: Vec<f64>,
}

impl MixedPrecision {
    fn new(st: &SchurStructure) -> Self {
        let n = st.n_f;
        let req =
            faer::linalg::cholesky::llt::factor::cholesky_in_place_scratch::<f32>(n, dense_par(n), Default::default());
        Self {
            factor: vec![0.0; n * n],
            mem: MemBuffer::new(req),
            r32: vec![0.0; n],
            residual: vec![0.0; n],
            sx: vec![0.0; n],
            t_e: vec![0.0; st.n_e_free],
        }
    }

    /// Assembles `S` (f32) and `b` (`rhs`, f64), then `x` solves `S x = b` to
    /// [`MIXED_PRECISION_TOLERANCE`]: the number of refinement steps, or None when it could not.
    fn solve(
        &mut self,
        st: &SchurStructure,
        lin: &Linearization,
        vinv: &[f64],
        d2: &[f64],
        rhs: &mut [f64],
        x: &mut [f64],
    ) -> Option<usize> {
        let n = st.n_f;
        let fp = SyncPtr(self.factor.as_mut_ptr());
        let rp = SyncPtr(rhs.as_mut_ptr());
        let max_d = SchurSolver::max_f_dim(st);
        (0..st.num_f_blocks()).into_par_iter().for_each_init(
            || (vec![0.0; max_d * MAX_ELIMINATED_SIZE], vec![0.0; max_d * n]),
            |(tbuf, slab), f1| {
                let d1 = st.f_dim[f1];
                let row0 = st.f_off[f1];
                // SAFETY: rows row0..row0+d1 of the f32 matrix and of rhs belong to this task.
                let r = unsafe { rp.slice(row0, d1) };
                let out = unsafe { fp.slice(row0 * n, d1 * n) };
                let mut target = RowTarget::Dense { slab: &mut slab[..d1 * n], n, row_cols: row0 + d1 };
                SchurSolver::assemble_row(st, lin, vinv, d2, f1, &mut target, Some(r), tbuf, false);
                for a in 0..d1 {
                    let i = row0 + a;
                    for (o, v) in out[a * n..a * n + i + 1].iter_mut().zip(&slab[a * n..a * n + i + 1]) {
                        *o = *v as f32;
                    }
                }
            },
        );
        if !factor_lower_rows_in_place(&mut self.factor, n, &mut self.mem) {
            return None;
        }
        let b: &[f64] = rhs;
        let b_norm = dot(b, b).sqrt();
        x.iter_mut().for_each(|v| *v = 0.0);
        if b_norm == 0.0 {
            return Some(0);
        }
        self.residual.copy_from_slice(b);
        for step in 1..=MIXED_PRECISION_MAX_STEPS {
            // x += (L Lᵀ)⁻¹ r in f32.
            for (r32, r) in self.r32.iter_mut().zip(&self.residual) {
                *r32 = *r as f32;
            }
            solve_with_lower_rows(&self.factor, n, &mut self.r32);
            for (xi, zi) in x.iter_mut().zip(&self.r32) {
                *xi += *zi as f64;
            }
            // r = b − S x in f64.
            SchurSolver::implicit_matvec(st, lin, vinv, d2, &mut self.t_e, x, &mut self.sx);
            let mut r_norm2 = 0.0;
            for ((r, bi), sx) in self.residual.iter_mut().zip(b).zip(&self.sx) {
                *r = bi - sx;
                r_norm2 += *r * *r;
            }
            if !r_norm2.is_finite() {
                return None;
            }
            if r_norm2.sqrt() <= MIXED_PRECISION_TOLERANCE * b_norm {
                return Some(step);
            }
        }
        None
    }
}

/// Sparse-Cholesky state reused across iterations.
struct SparseState {
    /// CSC (upper triangle, column = scalar row of S) structure and value gather map.
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    gather: Vec<usize>,
    values: Vec<f64>,
    symbolic: SymbolicCholesky<usize>,
    l_values: Vec<f64>,
    /// S lower block structure: per F row, sorted columns ≤ row and value offsets.
    s_ptr: Vec<usize>,
    s_col: Vec<usize>,
    s_off: Vec<usize>,
    s_vals: Vec<f64>,
    mem: MemBuffer,
}

/// The linear solver with its buffers.
pub(crate) struct SchurSolver {
    pub kind: LinearSolverKind,
    vinv: Vec<f64>,
    /// `F = L⁻ᵀ` per eliminated block (dense GEMM path only).
    vfac: Vec<f64>,
    /// Dense path: eliminate with chunked GEMMs `S −= Z Zᵀ` (dense-enough tracks).
    use_gemm: bool,
    gemm_chunk: usize,
    gemm_cols: usize,
    zbuf: Vec<f64>,
    zv: Vec<f64>,
    rhs: Vec<f64>,
    dense: Vec<f64>,
    dense_mem: Option<MemBuffer>,
    /// Mixed-precision dense path: `S` rounded to f32 and factored there, then refined.
    mixed: Option<MixedPrecision>,
    sparse: Option<SparseState>,
    /// PCG state.
    precond: Vec<f64>,
    p_off: Vec<usize>,
    pcg_bufs: [Vec<f64>; 4],
    t_e: Vec<f64>,
    pub max_cg_iterations: usize,
    pub eta: f64,
    pub last_cg_iterations: usize,
    /// Mixed-precision solves that the f64 factorization had to redo.
    pub mixed_fallbacks: usize,
}

impl SchurSolver {
    pub fn new(
        st: &SchurStructure,
        kind: LinearSolverKind,
        max_cg_iterations: usize,
        eta: f64,
        gemm_min_density: f64,
        mixed_precision_min_unknowns: usize,
    ) -> Result<Self, String> {
        let n_f = st.n_f;
        let mut s = Self {
            kind,
            vinv: vec![0.0; st.v_len],
            vfac: Vec::new(),
            use_gemm: false,
            gemm_chunk: 0,
            gemm_cols: 0,
            zbuf: Vec::new(),
            zv: Vec::new(),
            rhs: vec![0.0; n_f],
            dense: Vec::new(),
            dense_mem: None,
            mixed: None,
            sparse: None,
            precond: Vec::new(),
            p_off: Vec::new(),
            pcg_bufs: Default::default(),
            t_e: Vec::new(),
            max_cg_iterations,
            eta,
            last_cg_iterations: 0,
            mixed_fallbacks: 0,
        };
        match kind {
            LinearSolverKind::DenseSchur => {
                let req = faer::linalg::cholesky::llt::factor::cholesky_in_place_scratch::<f64>(
                    n_f,
                    dense_par(n_f),
                    Default::default(),
                );
                s.dense_mem = Some(MemBuffer::new(req));
                // Fraction of Z = [W_e L_e⁻ᵀ]_e that is non-zero.
                let ne = st.num_e_blocks();
                let filled: usize = (0..ne)
                    .map(|e| (st.e_pair_ptr[e]..st.e_pair_ptr[e + 1]).map(|k| st.f_dim[st.pair_f[k]]).sum::<usize>())
                    .sum();
                let density = if ne == 0 || n_f == 0 { 0.0 } else { filled as f64 / (ne as f64 * n_f as f64) };
                if density >= gemm_min_density && ne > 0 {
                    let cols = st.e_dim.iter().copied().max().unwrap_or(0);
                    s.use_gemm = true;
                    s.gemm_cols = cols;
                    s.gemm_chunk = (GEMM_Z_DOUBLES / (cols * n_f).max(1)).clamp(1, ne);
                    s.zbuf = vec![0.0; n_f * cols * s.gemm_chunk];
                    s.zv = vec![0.0; cols * s.gemm_chunk];
                    s.vfac = vec![0.0; st.v_len];
                }
                if !s.use_gemm && n_f >= mixed_precision_min_unknowns {
                    s.mixed = Some(MixedPrecision::new(st));
                } else {
                    s.dense = vec![0.0; n_f * n_f];
                }
            }
            LinearSolverKind::SparseSchur => s.sparse = Some(build_sparse(st)?),
            LinearSolverKind::IterativeSchur => {
                let mut off = 0;
                for &d in &st.f_dim {
                    s.p_off.push(off);
                    off += d * d;
                }
                s.p_off.push(off);
                s.precond = vec![0.0; off];
                s.pcg_bufs = std::array::from_fn(|_| vec![0.0; n_f]);
                s.t_e = vec![0.0; st.n_e_free];
            }
        }
        Ok(s)
    }

    /// Solves `(JᵀJ + D²) y = −g` (`d2` = `D²` over the free coordinates) into `y`.
    pub fn solve(
        &mut self,
        st: &SchurStructure,
        lin: &Linearization,
        d2: &[f64],
        y: &mut [f64],
    ) -> Result<(), SolveFailure> {
        let n_f = st.n_f;
        // (V + D_E²)⁻¹ per eliminated block.
        let vip = SyncPtr(self.vinv.as_mut_ptr());
        let vfp = SyncPtr(self.vfac.as_mut_ptr());
        let with_fac = self.use_gemm;
        let ok = (0..st.num_e_blocks()).into_par_iter().all(|e| {
            let d = st.e_dim[e];
            let mut a = [0.0f64; 36];
            a[..d * d].copy_from_slice(&lin.v0[st.v_off[e]..st.v_off[e] + d * d]);
            for k in 0..d {
                a[k * d + k] += d2[n_f + st.e_off[e] + k];
            }
            // SAFETY: block e owns vinv[v_off[e]..v_off[e] + d²].
            let out = unsafe { vip.slice(st.v_off[e], d * d) };
            if with_fac {
                // SAFETY: as above, for vfac.
                let fac = unsafe { vfp.slice(st.v_off[e], d * d) };
                spd_inverse_and_factor_small(&a[..d * d], d, out, fac)
            } else {
                spd_inverse_small(&a[..d * d], d, out)
            }
        });
        if !ok {
            return Err(SolveFailure::NotPositiveDefinite);
        }
        let (yf, ye) = y.split_at_mut(n_f);
        if n_f > 0 {
            match self.kind {
                LinearSolverKind::DenseSchur => self.solve_dense(st, lin, d2, yf)?,
                LinearSolverKind::SparseSchur => self.solve_sparse(st, lin, d2, yf)?,
                LinearSolverKind::IterativeSchur => self.solve_pcg(st, lin, d2, yf)?,
            }
        }
        // Back substitution.
        let yf: &[f64] = yf;
        let yep = SyncPtr(ye.as_mut_ptr());
        let vinv = &self.vinv;
        (0..st.num_e_blocks()).into_par_iter().for_each(|e| {
            let d = st.e_dim[e];
            let mut t = [0.0f64; MAX_ELIMINATED_SIZE];
            let ge = &lin.g[n_f + st.e_off[e]..n_f + st.e_off[e] + d];
            for a in 0..d {
                t[a] = -ge[a];
            }
            for k in st.e_pair_ptr[e]..st.e_pair_ptr[e + 1] {
                let f = st.pair_f[k];
                let df = st.f_dim[f];
                let w = &lin.w[st.pair_w[k]..st.pair_w[k] + df * d];
                let x = &yf[st.f_off[f]..st.f_off[f] + df];
                for a in 0..df {
                    for b in 0..d {
                        t[b] -= w[a * d + b] * x[a];
                    }
                }
            }
            let vi = &vinv[st.v_off[e]..st.v_off[e] + d * d];
            // SAFETY: block e owns ye[e_off[e]..e_off[e] + d].
            let out = unsafe { yep.slice(st.e_off[e], d) };
            for a in 0..d {
                let mut s = 0.0;
                for b in 0..d {
                    s += vi[a * d + b] * t[b];
                }
                out[a] = s;
            }
        });
        if y.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(SolveFailure::NonFinite)
        }
    }

    /// Assembles row `f1` of `S` (columns ≤ f1, or the diagonal block only) and its rhs.
    #[allow(clippy::too_many_arguments)]
    fn assemble_row(
        st: &SchurStructure,
        lin: &Linearization,
        vinv: &[f64],
        d2: &[f64],
        f1: usize,
        target: &mut RowTarget,
        rhs: Option<&mut [f64]>,
        tbuf: &mut [f64],
        skip_e: bool,
    ) {
        let d1 = st.f_dim[f1];
        target.zero();
        // U.
        for k in st.u_ptr[f1]..st.u_ptr[f1 + 1] {
            let f2 = st.u_col[k];
            if f2 > f1 {
                break;
            }
            if let Some((off, ld)) = target.locate(st, f1, f2) {
                let d2_ = st.f_dim[f2];
                let blk = &lin.u0[st.u_off[k]..st.u_off[k] + d1 * d2_];
                let out = target.slab();
                for a in 0..d1 {
                    for b in 0..d2_ {
                        out[off + a * ld + b] += blk[a * d2_ + b];
                    }
                }
            }
        }
        // Damping.
        if let Some((off, ld)) = target.locate(st, f1, f1) {
            let out = target.slab();
            for a in 0..d1 {
                out[off + a * ld + a] += d2[st.f_off[f1] + a];
            }
        }
        let mut rhs = rhs;
        if let Some(r) = rhs.as_deref_mut() {
            for a in 0..d1 {
                r[a] = -lin.g[st.f_off[f1] + a];
            }
        }
        if skip_e {
            return;
        }
        // − W V⁻¹ Wᵀ and + W V⁻¹ g_E.
        for &(e, p1) in &st.f_e[st.f_e_ptr[f1]..st.f_e_ptr[f1 + 1]] {
            let de = st.e_dim[e];
            let w1 = &lin.w[st.pair_w[p1]..st.pair_w[p1] + d1 * de];
            let vi = &vinv[st.v_off[e]..st.v_off[e] + de * de];
            let t = &mut tbuf[..d1 * de];
            for a in 0..d1 {
                for l in 0..de {
                    let mut s = 0.0;
                    for m in 0..de {
                        s += w1[a * de + m] * vi[m * de + l];
                    }
                    t[a * de + l] = s;
                }
            }
            if let Some(r) = rhs.as_deref_mut() {
                let ge = &lin.g[st.n_f + st.e_off[e]..st.n_f + st.e_off[e] + de];
                for a in 0..d1 {
                    let mut s = 0.0;
                    for l in 0..de {
                        s += t[a * de + l] * ge[l];
                    }
                    r[a] += s;
                }
            }
            for k in st.e_pair_ptr[e]..st.e_pair_ptr[e + 1] {
                let f2 = st.pair_f[k];
                if f2 > f1 {
                    break;
                }
                let Some((off, ld)) = target.locate(st, f1, f2) else { continue };
                let d2_ = st.f_dim[f2];
                let w2 = &lin.w[st.pair_w[k]..st.pair_w[k] + d2_ * de];
                let out = target.slab();
                if de == 3 {
                    for a in 0..d1 {
                        let (t0, t1, t2) = (t[a * 3], t[a * 3 + 1], t[a * 3 + 2]);
                        let row = &mut out[off + a * ld..off + a * ld + d2_];
                        for (b, o) in row.iter_mut().enumerate() {
                            *o -= t0 * w2[b * 3] + t1 * w2[b * 3 + 1] + t2 * w2[b * 3 + 2];
                        }
                    }
                } else {
                    for a in 0..d1 {
                        for b in 0..d2_ {
                            let mut s = 0.0;
                            for l in 0..de {
                                s += t[a * de + l] * w2[b * de + l];
                            }
                            out[off + a * ld + b] -= s;
                        }
                    }
                }
            }
        }
    }

    fn max_f_dim(st: &SchurStructure) -> usize {
        st.f_dim.iter().copied().max().unwrap_or(0)
    }

    fn solve_dense(
        &mut self,
        st: &SchurStructure,
        lin: &Linearization,
        d2: &[f64],
        yf: &mut [f64],
    ) -> Result<(), SolveFailure> {
        let n = st.n_f;
        if let Some(mixed) = self.mixed.as_mut() {
            if let Some(steps) = mixed.solve(st, lin, &self.vinv, d2, &mut self.rhs, yf) {
                self.last_cg_iterations = steps;
                return Ok(());
            }
            self.mixed_fallbacks += 1;
            // Not positive definite in f32 or the refinement stalled: the f64 factorization
            // decides (its buffer is made on first need).
            if self.dense.is_empty() {
                self.dense = vec![0.0; n * n];
            }
        }
        let dp = SyncPtr(self.dense.as_mut_ptr());
        let rp = SyncPtr(self.rhs.as_mut_ptr());
        let vinv = &self.vinv;
        let use_gemm = self.use_gemm;
        let tlen = Self::max_f_dim(st) * MAX_ELIMINATED_SIZE;
        (0..st.num_f_blocks()).into_par_iter().for_each_init(
            || vec![0.0; tlen],
            |tbuf, f1| {
                let d1 = st.f_dim[f1];
                // SAFETY: rows f_off[f1]..f_off[f1]+d1 of the row-major buffer and of rhs
                // belong to this task only.
                let slab = unsafe { dp.slice(st.f_off[f1] * n, d1 * n) };
                let rhs = unsafe { rp.slice(st.f_off[f1], d1) };
                let mut target = RowTarget::Dense { slab, n, row_cols: st.f_off[f1] + d1 };
                Self::assemble_row(st, lin, vinv, d2, f1, &mut target, Some(rhs), tbuf, use_gemm);
            },
        );
        if use_gemm {
            self.eliminate_with_gemm(st, lin);
        }
        let mem = self.dense_mem.as_mut().expect("dense scratch");
        if !factor_lower_rows_in_place(&mut self.dense, n, mem) {
            return Err(SolveFailure::NotPositiveDefinite);
        }
        yf.copy_from_slice(&self.rhs);
        solve_with_lower_rows(&self.dense, n, yf);
        Ok(())
    }

    /// `S −= Σ_e M_e M_eᵀ`, `b += Σ_e M_e v_e` with `M_e = W_e F_e`, `v_e = F_eᵀ g_e`
    /// (`F_e F_eᵀ = (V_e + D_e²)⁻¹`), in chunks of points: `Z = [M_e]` (n_f × cols·chunk),
    /// one triangular GEMM and one GEMV per chunk.
    fn eliminate_with_gemm(&mut self, st: &SchurStructure, lin: &Linearization) {
        let n = st.n_f;
        let cols = self.gemm_cols;
        let ne = st.num_e_blocks();
        let par = dense_par(n);
        let mut e0 = 0;
        while e0 < ne {
            let e1 = (e0 + self.gemm_chunk).min(ne);
            let c = e1 - e0;
            let z = &mut self.zbuf[..n * cols * c];
            let zv = &mut self.zv[..cols * c];
            let vfac = &self.vfac;
            z.par_chunks_mut(n * cols).zip(zv.par_chunks_mut(cols)).enumerate().for_each(|(k, (zc, vc))| {
                let e = e0 + k;
                let d = st.e_dim[e];
                zc.iter_mut().for_each(|v| *v = 0.0);
                vc.iter_mut().for_each(|v| *v = 0.0);
                let f = &vfac[st.v_off[e]..st.v_off[e] + d * d];
                let ge = &lin.g[n + st.e_off[e]..n + st.e_off[e] + d];
                for l in 0..d {
                    let mut s = 0.0;
                    for m in 0..d {
                        s += f[m * d + l] * ge[m];
                    }
                    vc[l] = s;
                }
                for p in st.e_pair_ptr[e]..st.e_pair_ptr[e + 1] {
                    let fb = st.pair_f[p];
                    let df = st.f_dim[fb];
                    let w = &lin.w[st.pair_w[p]..st.pair_w[p] + df * d];
                    let r0 = st.f_off[fb];
                    for a in 0..df {
                        for l in 0..d {
                            let mut s = 0.0;
                            for m in 0..d {
                                s += w[a * d + m] * f[m * d + l];
                            }
                            zc[l * n + r0 + a] = s;
                        }
                    }
                }
            });
            let zm = faer::MatRef::from_column_major_slice(z, n, cols * c);
            let sview = MatMut::from_column_major_slice_mut(&mut self.dense, n, n).transpose_mut();
            faer::linalg::matmul::triangular::matmul(
                sview,
                faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
                faer::Accum::Add,
                zm,
                faer::linalg::matmul::triangular::BlockStructure::Rectangular,
                zm.transpose(),
                faer::linalg::matmul::triangular::BlockStructure::Rectangular,
                -1.0,
                par,
            );
            let vm = faer::MatRef::from_column_major_slice(zv, cols * c, 1);
            let rm = MatMut::from_column_major_slice_mut(&mut self.rhs, n, 1);
            faer::linalg::matmul::matmul(rm, faer::Accum::Add, zm, vm, 1.0, par);
            e0 = e1;
        }
    }

    fn solve_sparse(
        &mut self,
        st: &SchurStructure,
        lin: &Linearization,
        d2: &[f64],
        yf: &mut [f64],
    ) -> Result<(), SolveFailure> {
        let sp = self.sparse.as_mut().expect("sparse state");
        let vinv = &self.vinv;
        let svp = SyncPtr(sp.s_vals.as_mut_ptr());
        let rp = SyncPtr(self.rhs.as_mut_ptr());
        let tlen = Self::max_f_dim(st) * MAX_ELIMINATED_SIZE;
        let nfb = st.num_f_blocks();
        let (s_ptr, s_col, s_off) = (&sp.s_ptr, &sp.s_col, &sp.s_off);
        (0..nfb).into_par_iter().for_each_init(
            || (vec![0.0; tlen], vec![NONE; nfb]),
            |(tbuf, colpos), f1| {
                let d1 = st.f_dim[f1];
                let k0 = s_ptr[f1];
                let k1 = s_ptr[f1 + 1];
                let base = s_off[k0];
                let end = s_off[k1];
                // SAFETY: row f1's block values and rhs entries belong to this task only.
                let slab = unsafe { svp.slice(base, end - base) };
                let rhs = unsafe { rp.slice(st.f_off[f1], d1) };
                for k in k0..k1 {
                    colpos[s_col[k]] = k;
                }
                let mut target = RowTarget::Sparse { slab, base, offs: s_off, colpos };
                Self::assemble_row(st, lin, vinv, d2, f1, &mut target, Some(rhs), tbuf, false);
                let RowTarget::Sparse { colpos, .. } = target else { unreachable!() };
                for k in k0..k1 {
                    colpos[s_col[k]] = NONE;
                }
            },
        );
        let (vals, gather) = (&mut sp.values, &sp.gather);
        vals.par_iter_mut().zip(gather.par_iter()).for_each(|(v, &g)| *v = sp.s_vals[g]);
        let n = st.n_f;
        let symbolic =
            unsafe { faer::sparse::SymbolicSparseColMatRef::new_unchecked(n, n, &sp.col_ptr, None, &sp.row_idx) };
        let a = SparseColMatRef::new(symbolic, &sp.values);
        let par = Par::rayon(0);
        let llt = sp
            .symbolic
            .factorize_numeric_llt(
                &mut sp.l_values,
                a,
                Side::Upper,
                LltRegularization::default(),
                par,
                MemStack::new(&mut sp.mem),
                Default::default(),
            )
            .map_err(|_| SolveFailure::NotPositiveDefinite)?;
        let llt: LltRef<'_, usize, f64> = llt;
        yf.copy_from_slice(&self.rhs);
        let x = MatMut::from_column_major_slice_mut(yf, n, 1);
        llt.solve_in_place_with_conj(Conj::No, x, par, MemStack::new(&mut sp.mem));
        Ok(())
    }

    /// `z = S x` without forming `S`.
    fn implicit_matvec(
        st: &SchurStructure,
        lin: &Linearization,
        vinv: &[f64],
        d2: &[f64],
        t_e: &mut [f64],
        x: &[f64],
        z: &mut [f64],
    ) {
        let tp = SyncPtr(t_e.as_mut_ptr());
        (0..st.num_e_blocks()).into_par_iter().for_each(|e| {
            let d = st.e_dim[e];
            let mut s = [0.0f64; MAX_ELIMINATED_SIZE];
            for k in st.e_pair_ptr[e]..st.e_pair_ptr[e + 1] {
                let f = st.pair_f[k];
                let df = st.f_dim[f];
                let w = &lin.w[st.pair_w[k]..st.pair_w[k] + df * d];
                let xf = &x[st.f_off[f]..st.f_off[f] + df];
                for a in 0..df {
                    for b in 0..d {
                        s[b] += w[a * d + b] * xf[a];
                    }
                }
            }
            let vi = &vinv[st.v_off[e]..st.v_off[e] + d * d];
            // SAFETY: block e owns t_e[e_off[e]..e_off[e] + d].
            let out = unsafe { tp.slice(st.e_off[e], d) };
            for a in 0..d {
                let mut v = 0.0;
                for b in 0..d {
                    v += vi[a * d + b] * s[b];
                }
                out[a] = v;
            }
        });
        let t_e: &[f64] = t_e;
        let zp = SyncPtr(z.as_mut_ptr());
        (0..st.num_f_blocks()).into_par_iter().for_each(|f| {
            let d = st.f_dim[f];
            // SAFETY: z[f_off[f]..f_off[f] + d] belongs to this task only.
            let out = unsafe { zp.slice(st.f_off[f], d) };
            for a in 0..d {
                out[a] = d2[st.f_off[f] + a] * x[st.f_off[f] + a];
            }
            for k in st.u_ptr[f]..st.u_ptr[f + 1] {
                let f2 = st.u_col[k];
                let d2_ = st.f_dim[f2];
                let blk = &lin.u0[st.u_off[k]..st.u_off[k] + d * d2_];
                let xf = &x[st.f_off[f2]..st.f_off[f2] + d2_];
                for a in 0..d {
                    let mut s = 0.0;
                    for b in 0..d2_ {
                        s += blk[a * d2_ + b] * xf[b];
                    }
                    out[a] += s;
                }
            }
            for &(e, k) in &st.f_e[st.f_e_ptr[f]..st.f_e_ptr[f + 1]] {
                let de = st.e_dim[e];
                let w = &lin.w[st.pair_w[k]..st.pair_w[k] + d * de];
                let te = &t_e[st.e_off[e]..st.e_off[e] + de];
                for a in 0..d {
                    let mut s = 0.0;
                    for b in 0..de {
                        s += w[a * de + b] * te[b];
                    }
                    out[a] -= s;
                }
            }
        });
    }

    fn solve_pcg(
        &mut self,
        st: &SchurStructure,
        lin: &Linearization,
        d2: &[f64],
        yf: &mut [f64],
    ) -> Result<(), SolveFailure> {
        // Preconditioner blocks (diagonal blocks of S), factored, and the rhs.
        let pp = SyncPtr(self.precond.as_mut_ptr());
        let rp = SyncPtr(self.rhs.as_mut_ptr());
        let vinv = &self.vinv;
        let tlen = Self::max_f_dim(st) * MAX_ELIMINATED_SIZE;
        let p_off = &self.p_off;
        let ok = (0..st.num_f_blocks())
            .into_par_iter()
            .map_init(
                || vec![0.0; tlen],
                |tbuf, f1| {
                    let d1 = st.f_dim[f1];
                    // SAFETY: preconditioner block f1 and rhs rows of f1 belong to this task only.
                    let block = unsafe { pp.slice(p_off[f1], d1 * d1) };
                    let rhs = unsafe { rp.slice(st.f_off[f1], d1) };
                    let mut target = RowTarget::Diag { block };
                    Self::assemble_row(st, lin, vinv, d2, f1, &mut target, Some(rhs), tbuf, false);
                    let RowTarget::Diag { block } = target else { unreachable!() };
                    // Symmetrize (only the lower part of the diagonal block is exact).
                    for a in 0..d1 {
                        for b in a + 1..d1 {
                            block[a * d1 + b] = block[b * d1 + a];
                        }
                    }
                    cholesky_in_place_small(block, d1)
                },
            )
            .all(|x| x);
        if !ok {
            return Err(SolveFailure::NotPositiveDefinite);
        }
        let [r, z, p, q] = &mut self.pcg_bufs;
        let precond = &self.precond;
        let apply_precond = |src: &[f64], dst: &mut [f64]| {
            let dp = SyncPtr(dst.as_mut_ptr());
            (0..st.num_f_blocks()).into_par_iter().for_each(|f| {
                let d = st.f_dim[f];
                // SAFETY: dst[f_off[f]..f_off[f] + d] belongs to this task only.
                let out = unsafe { dp.slice(st.f_off[f], d) };
                out.copy_from_slice(&src[st.f_off[f]..st.f_off[f] + d]);
                cholesky_solve_small(&precond[p_off[f]..p_off[f] + d * d], d, out);
            });
        };
        let b = &self.rhs;
        yf.iter_mut().for_each(|v| *v = 0.0);
        r.copy_from_slice(b);
        let norm_b = dot(b, b).sqrt();
        self.last_cg_iterations = 0;
        if norm_b == 0.0 {
            return Ok(());
        }
        apply_precond(r, z);
        p.copy_from_slice(z);
        let mut rz = dot(r, z);
        // Q(x) = xᵀ A x − 2 bᵀ x, evaluated as −xᵀ(b + r) (Ceres' ConjugateGradientsSolver).
        let mut q0 = 0.0;
        for it in 1..=self.max_cg_iterations {
            Self::implicit_matvec(st, lin, vinv, d2, &mut self.t_e, p, q);
            let pq = dot(p, q);
            if !(pq > 0.0) || !pq.is_finite() {
                // Not positive definite along p: keep the current iterate (Ceres stops too).
                if it == 1 {
                    return Err(SolveFailure::NotPositiveDefinite);
                }
                break;
            }
            let alpha = rz / pq;
            yf.par_iter_mut().zip(p.par_iter()).for_each(|(x, pv)| *x += alpha * pv);
            r.par_iter_mut().zip(q.par_iter()).for_each(|(rv, qv)| *rv -= alpha * qv);
            self.last_cg_iterations = it;
            let q1 = -dot(yf, b) - dot(yf, r);
            let zeta = it as f64 * (q1 - q0) / q1;
            if zeta < self.eta {
                break;
            }
            q0 = q1;
            apply_precond(r, z);
            let rz_new = dot(r, z);
            let beta = rz_new / rz;
            rz = rz_new;
            p.par_iter_mut().zip(z.par_iter()).for_each(|(pv, zv)| *pv = zv + beta * *pv);
        }
        Ok(())
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    if a.len() > 16384 {
        super::lm::deterministic_sum(a.len(), |i| a[i] * b[i])
    } else {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }
}

/// Where an assembled row of `S` goes.
enum RowTarget<'a> {
    /// Rows of a dense row-major `n × n` buffer; only columns `< row_cols` are used.
    Dense { slab: &'a mut [f64], n: usize, row_cols: usize },
    /// A block row of the block-sparse lower triangle.
    Sparse { slab: &'a mut [f64], base: usize, offs: &'a [usize], colpos: &'a mut Vec<usize> },
    /// Only the diagonal block.
    Diag { block: &'a mut [f64] },
}

impl RowTarget<'_> {
    fn zero(&mut self) {
        match self {
            RowTarget::Dense { slab, n, row_cols } => {
                let d1 = slab.len() / *n;
                for a in 0..d1 {
                    slab[a * *n..a * *n + *row_cols].iter_mut().for_each(|v| *v = 0.0);
                }
            }
            RowTarget::Sparse { slab, .. } => slab.iter_mut().for_each(|v| *v = 0.0),
            RowTarget::Diag { block } => block.iter_mut().for_each(|v| *v = 0.0),
        }
    }

    fn slab(&mut self) -> &mut [f64] {
        match self {
            RowTarget::Dense { slab, .. } | RowTarget::Sparse { slab, .. } => slab,
            RowTarget::Diag { block } => block,
        }
    }

    /// Offset of block (f1, f2) inside the slab and its row stride.
    #[inline]
    fn locate(&self, st: &SchurStructure, f1: usize, f2: usize) -> Option<(usize, usize)> {
        match self {
            RowTarget::Dense { n, .. } => Some((st.f_off[f2], *n)),
            RowTarget::Sparse { base, offs, colpos, .. } => {
                let k = colpos[f2];
                if k == NONE {
                    None
                } else {
                    Some((offs[k] - base, st.f_dim[f2]))
                }
            }
            RowTarget::Diag { .. } => {
                if f1 == f2 {
                    Some((0, st.f_dim[f1]))
                } else {
                    None
                }
            }
        }
    }
}

/// Builds the block-sparse lower structure of `S`, its CSC form and the symbolic factorization.
/// Block pattern of `S`'s lower triangle: per F row, the sorted F columns ≤ row that are
/// structurally non-zero (shared residual blocks or shared eliminated blocks).
fn lower_block_pattern(st: &SchurStructure) -> (Vec<usize>, Vec<usize>) {
    let nfb = st.num_f_blocks();
    let mut s_ptr = Vec::with_capacity(nfb + 1);
    let mut s_col = Vec::new();
    let mut mark = vec![NONE; nfb];
    for f1 in 0..nfb {
        s_ptr.push(s_col.len());
        let start = s_col.len();
        let mut add = |f2: usize, s_col: &mut Vec<usize>| {
            if f2 <= f1 && mark[f2] != f1 {
                mark[f2] = f1;
                s_col.push(f2);
            }
        };
        add(f1, &mut s_col);
        for k in st.u_ptr[f1]..st.u_ptr[f1 + 1] {
            add(st.u_col[k], &mut s_col);
        }
        for &(e, _) in &st.f_e[st.f_e_ptr[f1]..st.f_e_ptr[f1 + 1]] {
            for k in st.e_pair_ptr[e]..st.e_pair_ptr[e + 1] {
                let f2 = st.pair_f[k];
                if f2 > f1 {
                    break;
                }
                add(f2, &mut s_col);
            }
        }
        s_col[start..].sort_unstable();
    }
    s_ptr.push(s_col.len());
    (s_ptr, s_col)
}

/// Fraction of the lower triangle of `S`'s Cholesky factor that is non-zero after AMD ordering,
/// computed on the block pattern (one node per F block, so it is cheap even when the scalar
/// factor would be large). Close to 1 means the sparse factorization does dense work with
/// sparse bookkeeping: more memory and time than the dense one.
pub(crate) fn block_factor_fill(st: &SchurStructure) -> Result<f64, String> {
    let nfb = st.num_f_blocks();
    if nfb == 0 {
        return Ok(0.0);
    }
    let (s_ptr, s_col) = lower_block_pattern(st);
    // Lower triangle by rows = upper triangle by columns.
    let pattern = SymbolicSparseColMat::new_checked(nfb, nfb, s_ptr, None, s_col);
    // Simplicial structure: `len_val` is then exactly nnz(L) (supernodal storage pads blocks).
    let params = CholeskySymbolicParams {
        supernodal_flop_ratio_threshold: faer::sparse::linalg::SupernodalThreshold::FORCE_SIMPLICIAL,
        ..Default::default()
    };
    let symbolic = factorize_symbolic_cholesky(pattern.as_ref(), Side::Upper, SymmetricOrdering::Amd, params)
        .map_err(|e| format!("block symbolic Cholesky failed: {e:?}"))?;
    Ok(symbolic.len_val() as f64 / (nfb * (nfb + 1) / 2) as f64)
}

fn build_sparse(st: &SchurStructure) -> Result<SparseState, String> {
    let nfb = st.num_f_blocks();
    let (s_ptr, s_col) = lower_block_pattern(st);
    let mut s_off = Vec::with_capacity(s_col.len() + 1);
    let mut len = 0;
    for f1 in 0..nfb {
        for k in s_ptr[f1]..s_ptr[f1 + 1] {
            s_off.push(len);
            len += st.f_dim[f1] * st.f_dim[s_col[k]];
        }
    }
    s_off.push(len);
    // CSC of the upper triangle: column I = scalar row I of S, rows J ≤ I ascending.
    let n = st.n_f;
    let mut col_ptr = Vec::with_capacity(n + 1);
    let mut row_idx = Vec::new();
    let mut gather = Vec::new();
    for f1 in 0..nfb {
        let d1 = st.f_dim[f1];
        for a in 0..d1 {
            col_ptr.push(row_idx.len());
            for k in s_ptr[f1]..s_ptr[f1 + 1] {
                let f2 = s_col[k];
                let d2 = st.f_dim[f2];
                let bmax = if f2 == f1 { a + 1 } else { d2 };
                for b in 0..bmax {
                    row_idx.push(st.f_off[f2] + b);
                    gather.push(s_off[k] + a * d2 + b);
                }
            }
        }
    }
    col_ptr.push(row_idx.len());
    let symbolic_a = SymbolicSparseColMat::new_checked(n, n, col_ptr.clone(), None, row_idx.clone());
    let symbolic = factorize_symbolic_cholesky(
        symbolic_a.as_ref(),
        Side::Upper,
        SymmetricOrdering::Amd,
        CholeskySymbolicParams::default(),
    )
    .map_err(|e| format!("sparse symbolic Cholesky failed: {e:?}"))?;
    let par = Par::rayon(0);
    let req = symbolic
        .factorize_numeric_llt_scratch::<f64>(par, Default::default())
        .or(symbolic.solve_in_place_scratch::<f64>(1, par));
    let l_values = vec![0.0; symbolic.len_val()];
    let nnz = row_idx.len();
    Ok(SparseState {
        col_ptr,
        row_idx,
        gather,
        values: vec![0.0; nnz],
        symbolic,
        l_values,
        s_ptr,
        s_col,
        s_off,
        s_vals: vec![0.0; len],
        mem: MemBuffer::new(req),
    })
}
