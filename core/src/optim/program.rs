//! The compiled form of a [`Problem`] that the solver iterates on: the variable/constant
//! split, the Schur partition (eliminated "E" blocks vs. reduced "F" blocks), the block-sparse
//! Jacobian layout, and the parallel residual/Jacobian evaluation with Ceres' robust-loss
//! correction.
//!
//! # Layouts
//!
//! * Free (tangent) coordinates: F blocks first, then E blocks; `free_offset[b]` is where
//!   block `b`'s free coordinates start. The reduced camera system is indexed by `[0, n_f)`.
//! * Jacobian: per residual block `r` (rows `m_r`) and per variable parameter block of `r`, a
//!   row-major `m_r × free_size` matrix, stored contiguously residual after residual in the
//!   *storage order* (residual blocks grouped by their eliminated block, like Ceres' Schur
//!   program, so the per-point passes stream through memory). Columns are the block's free
//!   tangent coordinates, multiplied by the Jacobi scaling.
//!
//! # Robust loss correction (Ceres' `Corrector`, Triggs et al. §4.3)
//!
//! With `s = ‖r‖²` and `[ρ, ρ', ρ'']`: if `s = 0` or `ρ'' ≤ 0`, `r̃ = √ρ' r` and `J̃ = √ρ' J`;
//! otherwise `α = 1 − √(1 + 2 s ρ''/ρ')`, `r̃ = √ρ' / (1 − α) r` and
//! `J̃ = √ρ' (I − α r rᵀ / s) J`. Then `½‖r̃ + J̃ δ‖²` is the second-order model of `½ ρ` and
//! `J̃ᵀ r̃ = ρ' Jᵀ r` is the exact gradient. The block's cost is `½ ρ(s)`.

use rayon::prelude::*;

use super::loss::LossError;
use super::manifold::Manifold;
use super::problem::{Problem, ProblemError, MAX_BLOCKS_PER_RESIDUAL};

/// Marks "no entry" in index arrays.
pub(crate) const NONE: usize = usize::MAX;

/// Residual blocks per parallel evaluation chunk.
const EVAL_CHUNK: usize = 512;

/// The role of a parameter block in the compiled program.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Role {
    Constant,
    /// Reduced-system block with its index among F blocks.
    F(usize),
    /// Eliminated block with its index among E blocks.
    E(usize),
}

/// One (residual block, parameter block) incidence.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Slot {
    pub block: usize,
    pub role: Role,
    /// Offset of this slot's `m × free_size` Jacobian in the Jacobian array (NONE if constant).
    pub jac_offset: usize,
}

/// Why an evaluation failed.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum EvalFailure {
    /// A cost function returned false or produced a non-finite value.
    Residual(usize),
    Loss(LossError),
}

pub(crate) struct Program {
    /// Current ambient values of every block, concatenated.
    pub x: Vec<f64>,
    pub block_offset: Vec<usize>,
    pub manifolds: Vec<Manifold>,
    #[allow(dead_code)]
    pub roles: Vec<Role>,
    pub free_offset: Vec<usize>,
    pub free_size: Vec<usize>,
    /// Per block, its free tangent coordinates (indices into the tangent).
    pub free_coords: Vec<Vec<usize>>,
    pub f_blocks: Vec<usize>,
    pub e_blocks: Vec<usize>,
    /// Number of free coordinates in F blocks (the reduced system size) and in total.
    pub n_f: usize,
    pub n_free: usize,
    /// Start of residual block r's residuals (and `res_m[r]` values) in the residual vector.
    pub res_start: Vec<usize>,
    pub res_m: Vec<usize>,
    pub num_residuals: usize,
    /// Storage order: position → residual block.
    pub order: Vec<usize>,
    pub slot_start: Vec<usize>,
    pub slots: Vec<Slot>,
    pub jac_len: usize,
    /// For each residual block: the slot index of its variable E block, or NONE.
    pub res_e_slot: Vec<usize>,
    /// Evaluation chunks: range of storage positions, residual range, Jacobian range.
    chunks: Vec<(std::ops::Range<usize>, std::ops::Range<usize>, std::ops::Range<usize>)>,
    max_m: usize,
    max_full_jac: usize,
}

impl Program {
    /// Compiles a problem. Fails when a residual block touches two variable eliminated blocks.
    pub fn new(problem: &Problem) -> Result<Self, ProblemError> {
        let nb = problem.blocks.len();
        let mut block_offset = Vec::with_capacity(nb);
        let mut x = Vec::new();
        let mut manifolds = Vec::with_capacity(nb);
        let mut free_size = vec![0; nb];
        let mut free_coords = vec![Vec::new(); nb];
        let mut roles = vec![Role::Constant; nb];
        // Blocks no residual depends on stay constant (they have no information).
        let mut used = vec![false; nb];
        for r in &problem.residuals {
            for &b in &r.blocks {
                used[b] = true;
            }
        }
        let mut f_blocks = Vec::new();
        let mut e_blocks = Vec::new();
        for (b, block) in problem.blocks.iter().enumerate() {
            block_offset.push(x.len());
            x.extend_from_slice(&block.values);
            manifolds.push(block.manifold);
            if used[b] && block.free_size() > 0 {
                free_coords[b] =
                    (0..block.manifold.tangent_size()).filter(|&c| !block.constant_coordinates[c]).collect();
                free_size[b] = free_coords[b].len();
                if block.eliminated {
                    roles[b] = Role::E(e_blocks.len());
                    e_blocks.push(b);
                } else {
                    roles[b] = Role::F(f_blocks.len());
                    f_blocks.push(b);
                }
            }
        }
        let mut free_offset = vec![NONE; nb];
        let mut n = 0;
        for &b in &f_blocks {
            free_offset[b] = n;
            n += free_size[b];
        }
        let n_f = n;
        for &b in &e_blocks {
            free_offset[b] = n;
            n += free_size[b];
        }
        let n_free = n;

        // Slots per residual (id order), then the storage order: residual blocks grouped by
        // their eliminated block (Ceres orders its Schur program the same way), so that the
        // per-point passes stream through memory; residuals without one come last.
        let nr = problem.residuals.len();
        let mut slot_start = Vec::with_capacity(nr + 1);
        let mut slots: Vec<Slot> = Vec::new();
        let mut res_e_slot = Vec::with_capacity(nr);
        let mut res_m = Vec::with_capacity(nr);
        let mut max_m = 0;
        let mut max_full_jac = 0;
        for (ri, r) in problem.residuals.iter().enumerate() {
            let m = r.cost.num_residuals();
            max_m = max_m.max(m);
            res_m.push(m);
            slot_start.push(slots.len());
            let mut e_slot = NONE;
            let mut full = 0;
            for &b in &r.blocks {
                full += m * manifolds[b].tangent_size();
                let role = roles[b];
                if let Role::E(_) = role {
                    if e_slot != NONE {
                        return Err(ProblemError::TwoEliminatedBlocks { residual: ri, a: slots[e_slot].block, b });
                    }
                    e_slot = slots.len();
                }
                slots.push(Slot { block: b, role, jac_offset: NONE });
            }
            max_full_jac = max_full_jac.max(full);
            res_e_slot.push(e_slot);
        }
        slot_start.push(slots.len());
        let e_of = |r: usize| match res_e_slot[r] {
            NONE => usize::MAX,
            s => match slots[s].role {
                Role::E(e) => e,
                _ => usize::MAX,
            },
        };
        let mut order: Vec<usize> = (0..nr).collect();
        order.sort_by_key(|&r| (e_of(r), r));
        let mut res_start = vec![0; nr];
        let mut jac = 0;
        let mut m_total = 0;
        let mut pos_res = Vec::with_capacity(nr + 1);
        let mut pos_jac = Vec::with_capacity(nr + 1);
        for &r in &order {
            pos_res.push(m_total);
            pos_jac.push(jac);
            res_start[r] = m_total;
            m_total += res_m[r];
            for s in &mut slots[slot_start[r]..slot_start[r + 1]] {
                if s.role != Role::Constant {
                    s.jac_offset = jac;
                    jac += res_m[r] * free_size[s.block];
                }
            }
        }
        pos_res.push(m_total);
        pos_jac.push(jac);
        let mut chunks = Vec::new();
        let mut start = 0;
        while start < nr {
            let end = (start + EVAL_CHUNK).min(nr);
            chunks.push((start..end, pos_res[start]..pos_res[end], pos_jac[start]..pos_jac[end]));
            start = end;
        }
        Ok(Self {
            x,
            block_offset,
            manifolds,
            roles,
            free_offset,
            free_size,
            free_coords,
            f_blocks,
            e_blocks,
            n_f,
            n_free,
            res_start,
            res_m,
            num_residuals: m_total,
            order,
            slot_start,
            slots,
            jac_len: jac,
            res_e_slot,
            chunks,
            max_m,
            max_full_jac,
        })
    }

    pub fn num_residuals(&self) -> usize {
        self.num_residuals
    }

    /// The residual range of residual block `r`.
    #[inline]
    pub fn res_range(&self, r: usize) -> std::ops::Range<usize> {
        self.res_start[r]..self.res_start[r] + self.res_m[r]
    }

    pub fn num_residual_blocks(&self) -> usize {
        self.res_e_slot.len()
    }

    /// Ambient values of block `b` in `x`.
    #[inline]
    pub fn block_values<'a>(&self, x: &'a [f64], b: usize) -> &'a [f64] {
        &x[self.block_offset[b]..self.block_offset[b] + self.manifolds[b].ambient_size()]
    }

    /// `out = x ⊞ delta` for every block (`delta` in free coordinates; constant coordinates
    /// do not move).
    pub fn plus(&self, x: &[f64], delta: &[f64], out: &mut [f64]) {
        out.copy_from_slice(x);
        for b in 0..self.manifolds.len() {
            if self.free_size[b] == 0 {
                continue;
            }
            let m = self.manifolds[b];
            let mut full = [0.0; 16];
            let fo = self.free_offset[b];
            let t = m.tangent_size();
            if t > full.len() {
                // Large Euclidean blocks: update in place coordinate by coordinate.
                let off = self.block_offset[b];
                for (k, &c) in self.free_coords[b].iter().enumerate() {
                    out[off + c] = x[off + c] + delta[fo + k];
                }
                continue;
            }
            for (k, &c) in self.free_coords[b].iter().enumerate() {
                full[c] = delta[fo + k];
            }
            let off = self.block_offset[b];
            let a = m.ambient_size();
            m.plus(&x[off..off + a], &full[..t], &mut out[off..off + a]);
        }
    }

    /// Evaluates all residual blocks at `x` in parallel. Writes the (loss-corrected)
    /// residuals into `res`; with `jac`, the corrected Jacobians, columns multiplied by
    /// `scale` (free coordinates; None = 1). Returns the cost `½ Σ ρ(‖r‖²)`.
    pub fn evaluate(
        &self,
        problem: &Problem,
        x: &[f64],
        scale: Option<&[f64]>,
        res: &mut [f64],
        jac: Option<&mut [f64]>,
    ) -> Result<f64, EvalFailure> {
        debug_assert_eq!(res.len(), self.num_residuals());
        let with_jac = jac.is_some();
        // Split the output buffers at the chunk boundaries (contiguous, increasing).
        let mut parts: Vec<(&mut [f64], &mut [f64])> = Vec::with_capacity(self.chunks.len());
        {
            let mut res_rest: &mut [f64] = res;
            let mut jac_rest: &mut [f64] = jac.unwrap_or_default();
            let mut res_pos = 0;
            let mut jac_pos = 0;
            for (_, rr, jr) in &self.chunks {
                let (a, b) = std::mem::take(&mut res_rest).split_at_mut(rr.end - res_pos);
                res_pos = rr.end;
                res_rest = b;
                let jpart = if with_jac {
                    debug_assert_eq!(jr.start, jac_pos);
                    let (c, d) = std::mem::take(&mut jac_rest).split_at_mut(jr.end - jac_pos);
                    jac_pos = jr.end;
                    jac_rest = d;
                    c
                } else {
                    &mut []
                };
                parts.push((a, jpart));
            }
        }
        let results: Vec<Result<f64, EvalFailure>> = parts
            .into_par_iter()
            .zip(self.chunks.par_iter())
            .map_init(
                || (vec![0.0; self.max_m], vec![0.0; self.max_full_jac.max(1)]),
                |(rbuf, jbuf), ((res_part, jac_part), (rrange, resr, jacr))| {
                    let mut cost = 0.0;
                    for pos in rrange.clone() {
                        let r = self.order[pos];
                        let rs = self.res_start[r] - resr.start;
                        cost += self.evaluate_one(
                            problem,
                            x,
                            scale,
                            r,
                            &mut res_part[rs..rs + self.res_m[r]],
                            if with_jac { Some((&mut *jac_part, jacr.start)) } else { None },
                            rbuf,
                            jbuf,
                        )?;
                    }
                    Ok(cost)
                },
            )
            .collect();
        let mut cost = 0.0;
        for r in results {
            cost += r?;
        }
        Ok(cost)
    }

    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn evaluate_one(
        &self,
        problem: &Problem,
        x: &[f64],
        scale: Option<&[f64]>,
        r: usize,
        res_out: &mut [f64],
        jac_out: Option<(&mut [f64], usize)>,
        rbuf: &mut [f64],
        jbuf: &mut [f64],
    ) -> Result<f64, EvalFailure> {
        let rb = &problem.residuals[r];
        let m = res_out.len();
        let slots = &self.slots[self.slot_start[r]..self.slot_start[r + 1]];
        let mut params: [&[f64]; MAX_BLOCKS_PER_RESIDUAL] = [&[]; MAX_BLOCKS_PER_RESIDUAL];
        for (k, s) in slots.iter().enumerate() {
            params[k] = self.block_values(x, s.block);
        }
        let nblocks = slots.len();
        let residuals = &mut rbuf[..m];
        let ok = match jac_out {
            None => rb.cost.evaluate(&params[..nblocks], residuals, None),
            Some(_) => {
                let mut refs: [&mut [f64]; MAX_BLOCKS_PER_RESIDUAL] = Default::default();
                let mut rest: &mut [f64] = jbuf;
                for (k, s) in slots.iter().enumerate() {
                    let len = m * self.manifolds[s.block].tangent_size();
                    let (a, b) = std::mem::take(&mut rest).split_at_mut(len);
                    refs[k] = a;
                    rest = b;
                }
                rb.cost.evaluate(&params[..nblocks], residuals, Some(&mut refs[..nblocks]))
            }
        };
        if !ok || residuals.iter().any(|v| !v.is_finite()) {
            return Err(EvalFailure::Residual(r));
        }
        let sq: f64 = residuals.iter().map(|v| v * v).sum();
        let (cost, rho) = match rb.loss {
            None => (0.5 * sq, None),
            Some(l) => {
                let rho = problem.losses[l].evaluate(sq).map_err(EvalFailure::Loss)?;
                if !rho.iter().all(|v| v.is_finite()) {
                    return Err(EvalFailure::Residual(r));
                }
                (0.5 * rho[0], Some(rho))
            }
        };
        // Corrector (see the module docs).
        let (sqrt_rho1, residual_scaling, alpha_sq_norm) = match rho {
            None => (1.0, 1.0, 0.0),
            Some(rho) => {
                let sqrt_rho1 = rho[1].max(0.0).sqrt();
                if sq == 0.0 || rho[2] <= 0.0 {
                    (sqrt_rho1, sqrt_rho1, 0.0)
                } else {
                    let d = 1.0 + 2.0 * sq * rho[2] / rho[1];
                    let alpha = 1.0 - d.sqrt();
                    (sqrt_rho1, sqrt_rho1 / (1.0 - alpha), alpha / sq)
                }
            }
        };
        if let Some((jac_part, jac_base)) = jac_out {
            let mut full_off = 0;
            for s in slots {
                let t = self.manifolds[s.block].tangent_size();
                let full = &mut jbuf[full_off..full_off + m * t];
                full_off += m * t;
                if s.jac_offset == NONE {
                    continue;
                }
                if !full.iter().all(|v| v.is_finite()) {
                    return Err(EvalFailure::Residual(r));
                }
                if alpha_sq_norm != 0.0 {
                    for c in 0..t {
                        let mut rtj = 0.0;
                        for i in 0..m {
                            rtj += residuals[i] * full[i * t + c];
                        }
                        for i in 0..m {
                            full[i * t + c] = sqrt_rho1 * (full[i * t + c] - alpha_sq_norm * residuals[i] * rtj);
                        }
                    }
                } else if sqrt_rho1 != 1.0 {
                    full.iter_mut().for_each(|v| *v *= sqrt_rho1);
                }
                let fs = self.free_size[s.block];
                let fo = self.free_offset[s.block];
                let coords = &self.free_coords[s.block];
                let out = &mut jac_part[s.jac_offset - jac_base..s.jac_offset - jac_base + m * fs];
                for i in 0..m {
                    for (k, &c) in coords.iter().enumerate() {
                        let v = full[i * t + c];
                        out[i * fs + k] = match scale {
                            Some(sc) => v * sc[fo + k],
                            None => v,
                        };
                    }
                }
            }
        }
        for i in 0..m {
            res_out[i] = residuals[i] * residual_scaling;
        }
        Ok(cost)
    }

    /// Writes the solution back into the problem's blocks.
    pub fn write_back(&self, x: &[f64], problem: &mut Problem) {
        for (b, block) in problem.blocks.iter_mut().enumerate() {
            let off = self.block_offset[b];
            let len = block.values.len();
            block.values.copy_from_slice(&x[off..off + len]);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::optim::loss::{BuiltinLoss, LossKind, RobustLoss};
    use crate::optim::problem::CostFunction;

    /// r(x) = (x0² − 1, x0 x1 − 2, x1 − 3).
    struct Curve;
    impl CostFunction for Curve {
        fn num_residuals(&self) -> usize {
            3
        }
        fn parameter_manifolds(&self) -> &[Manifold] {
            &[Manifold::Euclidean(2)]
        }
        fn evaluate(&self, p: &[&[f64]], r: &mut [f64], j: Option<&mut [&mut [f64]]>) -> bool {
            let (a, b) = (p[0][0], p[0][1]);
            r[0] = a * a - 1.0;
            r[1] = a * b - 2.0;
            r[2] = b - 3.0;
            if let Some(j) = j {
                j[0].copy_from_slice(&[2.0 * a, 0.0, b, a, 0.0, 1.0]);
            }
            true
        }
    }

    /// ρ(s) = s + 0.1 s²: ρ'' > 0, so Ceres' full Triggs correction applies.
    struct Convex;
    impl RobustLoss for Convex {
        fn evaluate(&self, s: f64) -> Result<[f64; 3], LossError> {
            Ok([s + 0.1 * s * s, 1.0 + 0.2 * s, 0.2])
        }
        fn describe(&self) -> String {
            "convex".into()
        }
    }

    fn corrected(loss: Arc<dyn RobustLoss>, x: [f64; 2]) -> (f64, [f64; 3], [f64; 6]) {
        let mut problem = Problem::new();
        let b = problem.add_parameter_block(&x, Manifold::Euclidean(2)).unwrap();
        let l = problem.add_loss(loss);
        problem.add_residual_block(Arc::new(Curve), Some(l), &[b]).unwrap();
        let p = Program::new(&problem).unwrap();
        let mut res = [0.0; 3];
        let mut jac = [0.0; 6];
        let cost = p.evaluate(&problem, &p.x, None, &mut res, Some(&mut jac)).unwrap();
        (cost, res, jac)
    }

    fn raw(x: [f64; 2]) -> ([f64; 3], [f64; 6]) {
        let mut r = [0.0; 3];
        let mut j = [0.0; 6];
        Curve.evaluate(&[&x], &mut r, Some(&mut [&mut j[..]]));
        (r, j)
    }

    /// The corrected residuals/Jacobian give the exact gradient ρ' Jᵀ r (checked against
    /// finite differences of ½ρ) and, for ρ'' > 0, the Triggs Hessian ρ' JᵀJ + 2ρ'' Jᵀr rᵀJ;
    /// for ρ'' ≤ 0 (Cauchy) the Jacobian is √ρ' J, as in Ceres.
    #[test]
    fn robust_loss_correction_matches_ceres_corrector() {
        let x = [1.3, 0.7];
        let (r, j) = raw(x);
        let s: f64 = r.iter().map(|v| v * v).sum();
        let losses: Vec<(Arc<dyn RobustLoss>, bool)> =
            vec![(Arc::new(Convex), true), (Arc::new(BuiltinLoss::new(LossKind::Cauchy, 1.5).unwrap()), false)];
        for (loss, positive_curvature) in losses {
            let rho = loss.evaluate(s).unwrap();
            let (cost, rt, jt) = corrected(loss.clone(), x);
            assert!((cost - 0.5 * rho[0]).abs() < 1e-12);
            // Gradient.
            for c in 0..2 {
                let g: f64 = (0..3).map(|i| jt[i * 2 + c] * rt[i]).sum();
                let h = 1e-6;
                let mut xp = x;
                xp[c] += h;
                let mut xm = x;
                xm[c] -= h;
                let f = |x: [f64; 2]| {
                    let (r, _) = raw(x);
                    0.5 * loss.evaluate(r.iter().map(|v| v * v).sum()).unwrap()[0]
                };
                let fd = (f(xp) - f(xm)) / (2.0 * h);
                assert!((g - fd).abs() < 1e-6 * fd.abs().max(1.0), "gradient {g} vs {fd}");
                let exact: f64 = rho[1] * (0..3).map(|i| j[i * 2 + c] * r[i]).sum::<f64>();
                assert!((g - exact).abs() < 1e-10 * exact.abs().max(1.0));
            }
            // Gauss–Newton matrix.
            for a in 0..2 {
                for b in 0..2 {
                    let jtj: f64 = (0..3).map(|i| jt[i * 2 + a] * jt[i * 2 + b]).sum();
                    let plain: f64 = (0..3).map(|i| j[i * 2 + a] * j[i * 2 + b]).sum();
                    let jr_a: f64 = (0..3).map(|i| j[i * 2 + a] * r[i]).sum();
                    let jr_b: f64 = (0..3).map(|i| j[i * 2 + b] * r[i]).sum();
                    let expected =
                        if positive_curvature { rho[1] * plain + 2.0 * rho[2] * jr_a * jr_b } else { rho[1] * plain };
                    assert!((jtj - expected).abs() < 1e-9 * expected.abs().max(1.0), "{jtj} vs {expected}");
                }
            }
        }
    }

    #[test]
    fn two_eliminated_blocks_in_one_residual_are_rejected() {
        struct Two;
        impl CostFunction for Two {
            fn num_residuals(&self) -> usize {
                1
            }
            fn parameter_manifolds(&self) -> &[Manifold] {
                &[Manifold::Euclidean(1), Manifold::Euclidean(1)]
            }
            fn evaluate(&self, p: &[&[f64]], r: &mut [f64], _: Option<&mut [&mut [f64]]>) -> bool {
                r[0] = p[0][0] - p[1][0];
                true
            }
        }
        let mut problem = Problem::new();
        let a = problem.add_parameter_block(&[1.0], Manifold::Euclidean(1)).unwrap();
        let b = problem.add_parameter_block(&[2.0], Manifold::Euclidean(1)).unwrap();
        problem.set_eliminated(a, true).unwrap();
        problem.set_eliminated(b, true).unwrap();
        problem.add_residual_block(Arc::new(Two), None, &[a, b]).unwrap();
        assert!(matches!(Program::new(&problem), Err(ProblemError::TwoEliminatedBlocks { .. })));
        assert!(problem.add_parameter_block(&[f64::NAN], Manifold::Euclidean(1)).is_err());
        assert!(problem.add_residual_block(Arc::new(Two), None, &[a]).is_err());
    }
}
