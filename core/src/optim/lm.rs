//! Levenberg–Marquardt trust-region minimizer with Ceres' control logic
//! (`TrustRegionMinimizer` + `LevenbergMarquardtStrategy`, Ceres 2.2), on the Schur
//! complement linear solvers of [`super::schur`].
//!
//! # One iteration (Ceres' rules)
//!
//! * **Jacobi scaling** (`jacobi_scaling = true`): at iteration 0 the column scales
//!   `sⱼ = 1 / (1 + ‖J₀ eⱼ‖)` are computed once and every later Jacobian is `J S`.
//! * **LM step**: `diag = clamp(diag(JᵀJ), min_lm_diagonal, max_lm_diagonal)` (recomputed after
//!   each successful step, reused after a rejected one), `D² = diag / μ` with the trust-region
//!   radius `μ`, and `(JᵀJ + D²) y = −Jᵀ f`; the tangent step is `δ = S y`.
//! * **Model decrease** `L = −(J y)ᵀ (f + J y / 2)`; the step is *invalid* if `L ≤ 0`, the
//!   linear solver failed or `y` is not finite: then `μ ← μ / κ`, `κ ← 2κ` (κ starts at 2), and
//!   after `max_num_consecutive_invalid_steps` such steps the solve fails.
//! * **Convergence tests** on the candidate `x ⊞ δ` (in Ceres' order): parameter tolerance
//!   `‖δ‖ ≤ ε_x (‖x‖ + ε_x)`, function tolerance `|F(x) − F(x ⊞ δ)| ≤ ε_F F(x)` (both stop
//!   without taking the step), then the step quality `ρ = (F(x) − F(x ⊞ δ)) / L`.
//! * **Accept** if `ρ > min_relative_decrease`: `x ← x ⊞ δ`, re-linearize,
//!   `μ ← min(μ_max, μ / max(1/3, 1 − (2ρ − 1)³))`, `κ ← 2`. **Reject** otherwise: `μ ← μ / κ`,
//!   `κ ← 2κ`.
//! * **After every iteration**: stop at `max_num_iterations` iterations or
//!   `max_solver_time_in_seconds` (NO_CONVERGENCE), when the last step was successful and
//!   `max |x − (x ⊞ −g)| ≤ gradient_tolerance` (computed as Ceres does, see
//!   [`Manifold::ceres_projected_gradient_max_norm`]), or when `μ < min_trust_region_radius`
//!   (CONVERGENCE). The gradient test is also applied at the start.

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0)` also rejects NaN

use std::time::Instant;

use rayon::prelude::*;

use super::manifold::Manifold;
use super::problem::{Problem, ProblemError};
use super::program::{EvalFailure, Program};
use super::schur::{
    block_factor_fill, LinearSolverKind, Linearization, SchurSolver, SchurStructure, SolveFailure, MAX_ELIMINATED_SIZE,
};

/// Which linear solver to use for the reduced camera system.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinearSolverChoice {
    /// Dense for ≤ `dense_max_f_blocks` reduced blocks, sparse for ≤ `sparse_max_f_blocks`,
    /// iterative beyond.
    Auto {
        dense_max_f_blocks: usize,
        sparse_max_f_blocks: usize,
    },
    Fixed(LinearSolverKind),
    /// This kind (what an automatic rule such as COLMAP's image-count thresholds chose), except
    /// that a sparse choice becomes dense when [`SolverOptions::dense_fill_switch`] says the
    /// sparse factor would be nearly full.
    Preferred(LinearSolverKind),
}

/// Solver options. [`SolverOptions::default`] is Ceres 2.2's `Solver::Options()` for the
/// fields that exist here; [`SolverOptions::colmap_bundle_adjustment`] is what COLMAP 4.x /
/// pycolmap 4.2.1's `BundleAdjustmentOptions().ceres.solver_options` holds.
#[derive(Debug, Clone, PartialEq)]
pub struct SolverOptions {
    pub max_num_iterations: usize,
    pub max_solver_time_in_seconds: f64,
    pub function_tolerance: f64,
    pub gradient_tolerance: f64,
    pub parameter_tolerance: f64,
    pub initial_trust_region_radius: f64,
    pub max_trust_region_radius: f64,
    pub min_trust_region_radius: f64,
    pub min_relative_decrease: f64,
    pub min_lm_diagonal: f64,
    pub max_lm_diagonal: f64,
    pub max_num_consecutive_invalid_steps: usize,
    pub jacobi_scaling: bool,
    pub linear_solver: LinearSolverChoice,
    /// PCG (iterative Schur) iteration cap and forcing constant `η`.
    pub max_linear_solver_iterations: usize,
    pub eta: f64,
    /// Dense Schur: eliminate the points with chunked GEMMs (`S −= Z Zᵀ`) when at least this
    /// fraction of `Z` is non-zero (dense tracks), else block by block.
    pub dense_gemm_min_density: f64,
    /// Automatic choices only ([`LinearSolverChoice::Auto`] / [`LinearSolverChoice::Preferred`]):
    /// a sparse Schur choice is solved dense instead when the AMD-ordered Cholesky factor of the
    /// reduced camera matrix would have at least this fraction of its lower triangle non-zero
    /// (block pattern) and the matrix has at most [`MAX_DENSE_SWITCH_UNKNOWNS`] unknowns. Such
    /// a factor is dense work with sparse bookkeeping: the dense path needs less memory and time
    /// (1,000 images / 100k points: 1.2 GB instead of 2.9 GB peak, see docs/benchmarks.md).
    pub dense_fill_switch: f64,
    /// Automatic choices only: an iterative Schur choice (COLMAP's rule for more than 1,000
    /// images) is solved by the sparse direct solver instead when the AMD-ordered Cholesky
    /// factor of the reduced camera matrix would hold at most this many values (estimated on
    /// the block pattern: block entries × the mean block size squared). Why: PCG converges
    /// slowly on long, thin camera graphs (a street, a corridor: the error travels one
    /// neighbourhood per iteration), whose factor stays small. Default 50 M values (400 MB);
    /// 0 disables.
    pub sparse_switch_max_factor_entries: usize,
    /// Dense Schur with at least this many unknowns: assemble and factor the reduced matrix in
    /// f32 and refine the solution in f64 to a relative residual of 1e-10, falling back to the
    /// f64 factorization when that fails. Default 2,000 (below, f64 is cheap); `usize::MAX`
    /// disables it. Measured on 1,000 images / 100k points (docs/benchmarks.md).
    pub dense_mixed_precision_min_unknowns: usize,
}

/// Largest reduced camera system that the fill rule moves to the dense solver (its `n²` f64
/// buffer is then at most 1.25 GB).
pub const MAX_DENSE_SWITCH_UNKNOWNS: usize = 12_500;

/// Values of the reduced camera matrix's Cholesky factor, from the block pattern's fill
/// ([`block_factor_fill`]) and the mean F-block size.
fn estimated_factor_entries(st: &SchurStructure) -> Result<f64, String> {
    let nfb = st.num_f_blocks();
    if nfb == 0 {
        return Ok(0.0);
    }
    let blocks = block_factor_fill(st)? * (nfb * (nfb + 1) / 2) as f64;
    let mean = st.n_f as f64 / nfb as f64;
    Ok(blocks * mean * mean)
}

impl Default for SolverOptions {
    /// Ceres' defaults: tolerances 1e-6 / 1e-10 / 1e-8, 50 iterations, radius 1e4.
    fn default() -> Self {
        Self {
            max_num_iterations: 50,
            max_solver_time_in_seconds: 1e9,
            function_tolerance: 1e-6,
            gradient_tolerance: 1e-10,
            parameter_tolerance: 1e-8,
            initial_trust_region_radius: 1e4,
            max_trust_region_radius: 1e16,
            min_trust_region_radius: 1e-32,
            min_relative_decrease: 1e-3,
            min_lm_diagonal: 1e-6,
            max_lm_diagonal: 1e32,
            max_num_consecutive_invalid_steps: 5,
            jacobi_scaling: true,
            linear_solver: LinearSolverChoice::Auto { dense_max_f_blocks: 100, sparse_max_f_blocks: 2000 },
            max_linear_solver_iterations: 500,
            eta: 1e-1,
            dense_gemm_min_density: 0.05,
            dense_fill_switch: 0.5,
            sparse_switch_max_factor_entries: 50_000_000,
            dense_mixed_precision_min_unknowns: 2_000,
        }
    }
}

impl SolverOptions {
    /// COLMAP's `CeresBundleAdjustmentOptions` solver options (pycolmap 4.2.1):
    /// function tolerance 0, gradient tolerance 1e-4, parameter tolerance 0, 100 iterations,
    /// 200 linear-solver iterations, 10 consecutive invalid steps; the rest Ceres' defaults.
    pub fn colmap_bundle_adjustment() -> Self {
        Self {
            max_num_iterations: 100,
            function_tolerance: 0.0,
            gradient_tolerance: 1e-4,
            parameter_tolerance: 0.0,
            max_num_consecutive_invalid_steps: 10,
            max_linear_solver_iterations: 200,
            ..Self::default()
        }
    }
}

/// Ceres' termination types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TerminationType {
    Convergence,
    NoConvergence,
    Failure,
}

impl TerminationType {
    pub fn name(self) -> &'static str {
        match self {
            Self::Convergence => "CONVERGENCE",
            Self::NoConvergence => "NO_CONVERGENCE",
            Self::Failure => "FAILURE",
        }
    }
}

/// What happened during a solve.
#[derive(Debug, Clone, PartialEq)]
pub struct SolverSummary {
    pub termination: TerminationType,
    /// Why it stopped, in words (Ceres' message style).
    pub message: String,
    pub initial_cost: f64,
    pub final_cost: f64,
    /// LM iterations (successful + unsuccessful steps).
    pub iterations: usize,
    pub successful_steps: usize,
    pub linear_solver: Option<LinearSolverKind>,
    pub num_residuals: usize,
    pub num_free_parameters: usize,
    pub total_time_s: f64,
    /// Total PCG iterations (iterative Schur) or iterative-refinement steps (mixed-precision
    /// dense Schur).
    pub linear_solver_iterations: usize,
    /// Mixed-precision dense solves that fell back to the f64 factorization.
    pub mixed_precision_fallbacks: usize,
    /// Wall time in residual/Jacobian evaluation, in forming `JᵀJ` blocks, and in the linear
    /// solves (Schur complement, factorization, back substitution).
    pub time_evaluate_s: f64,
    pub time_linearize_s: f64,
    pub time_linear_solve_s: f64,
}

/// Errors that stop a solve before it starts (or a loss failure).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    #[error("invalid problem: {0}")]
    Problem(#[from] ProblemError),
    #[error(
        "eliminated parameter block {block} has {size} free coordinates, at most {MAX_ELIMINATED_SIZE} are supported"
    )]
    EliminatedBlockTooLarge { block: usize, size: usize },
    #[error("residual block {0} cannot be evaluated at the initial point (cost function failed or returned a non-finite value)")]
    InitialEvaluation(usize),
    #[error(transparent)]
    Loss(#[from] super::loss::LossError),
    #[error("linear solver setup failed: {0}")]
    LinearSolver(String),
}

/// Solves `problem` in place (its blocks receive the best point found).
pub fn solve(problem: &mut Problem, options: &SolverOptions) -> Result<SolverSummary, SolveError> {
    let t0 = Instant::now();
    let program = Program::new(problem)?;
    for &b in &program.e_blocks {
        if program.free_size[b] > MAX_ELIMINATED_SIZE {
            return Err(SolveError::EliminatedBlockTooLarge { block: b, size: program.free_size[b] });
        }
    }
    let n_res = program.num_residuals();
    let mut res = vec![0.0; n_res];
    let mut summary = SolverSummary {
        termination: TerminationType::Convergence,
        message: String::new(),
        initial_cost: 0.0,
        final_cost: 0.0,
        iterations: 0,
        successful_steps: 0,
        linear_solver: None,
        num_residuals: n_res,
        num_free_parameters: program.n_free,
        total_time_s: 0.0,
        linear_solver_iterations: 0,
        mixed_precision_fallbacks: 0,
        time_evaluate_s: 0.0,
        time_linearize_s: 0.0,
        time_linear_solve_s: 0.0,
    };
    let mut x = program.x.clone();
    if program.n_free == 0 {
        let cost = program.evaluate(problem, &x, None, &mut res, None).map_err(|e| match e {
            EvalFailure::Residual(r) => SolveError::InitialEvaluation(r),
            EvalFailure::Loss(l) => SolveError::Loss(l),
        })?;
        summary.initial_cost = cost;
        summary.final_cost = cost;
        summary.message = "no free parameters".into();
        summary.total_time_s = t0.elapsed().as_secs_f64();
        return Ok(summary);
    }
    let st = SchurStructure::new(&program);
    let (kind, automatic) = match options.linear_solver {
        LinearSolverChoice::Fixed(k) => (k, false),
        LinearSolverChoice::Preferred(k) => (k, true),
        LinearSolverChoice::Auto { dense_max_f_blocks, sparse_max_f_blocks } => {
            let nf = st.num_f_blocks();
            let k = if nf <= dense_max_f_blocks {
                LinearSolverKind::DenseSchur
            } else if nf <= sparse_max_f_blocks {
                LinearSolverKind::SparseSchur
            } else {
                LinearSolverKind::IterativeSchur
            };
            (k, true)
        }
    };
    let kind = if automatic
        && kind == LinearSolverKind::IterativeSchur
        && options.sparse_switch_max_factor_entries > 0
        && estimated_factor_entries(&st).map_err(SolveError::LinearSolver)?
            <= options.sparse_switch_max_factor_entries as f64
    {
        LinearSolverKind::SparseSchur
    } else {
        kind
    };
    let kind = if automatic
        && kind == LinearSolverKind::SparseSchur
        && st.n_f <= MAX_DENSE_SWITCH_UNKNOWNS
        && block_factor_fill(&st).map_err(SolveError::LinearSolver)? >= options.dense_fill_switch
    {
        LinearSolverKind::DenseSchur
    } else {
        kind
    };
    summary.linear_solver = Some(kind);
    let mut solver = SchurSolver::new(
        &st,
        kind,
        options.max_linear_solver_iterations,
        options.eta,
        options.dense_gemm_min_density,
        options.dense_mixed_precision_min_unknowns,
    )
    .map_err(SolveError::LinearSolver)?;
    let mut jac = vec![0.0; program.jac_len];
    let mut lin = Linearization::new(&st);

    // Iteration 0: evaluate, Jacobi scaling, linearize.
    let mut cost = program.evaluate(problem, &x, None, &mut res, Some(&mut jac)).map_err(|e| match e {
        EvalFailure::Residual(r) => SolveError::InitialEvaluation(r),
        EvalFailure::Loss(l) => SolveError::Loss(l),
    })?;
    summary.initial_cost = cost;
    lin.compute(&st, &program, &jac, &res);
    let n = program.n_free;
    let scale: Vec<f64> =
        if options.jacobi_scaling { lin.diag.iter().map(|&d| 1.0 / (1.0 + d.sqrt())).collect() } else { vec![1.0; n] };
    if options.jacobi_scaling {
        apply_scale_to_jacobian(&program, &mut jac, &scale);
        lin.compute(&st, &program, &jac, &res);
    }
    let mut grad_max = gradient_max_norm(&program, &x, &lin.g, &scale);

    let mut radius = options.initial_trust_region_radius;
    let mut decrease_factor = 2.0;
    let mut reuse_diagonal = false;
    let mut lm_diag = vec![0.0; n];
    let mut d2 = vec![0.0; n];
    let mut y = vec![0.0; n];
    let mut delta = vec![0.0; n];
    let mut x_cand = x.clone();
    let mut res_cand = vec![0.0; n_res];
    let mut consecutive_invalid = 0usize;
    let mut last_step_successful = true;

    let finish = |summary: &mut SolverSummary, t: TerminationType, msg: String, cost: f64| {
        summary.termination = t;
        summary.message = msg;
        summary.final_cost = cost;
    };

    loop {
        // FinalizeIterationAndCheckIfMinimizerCanContinue.
        if t0.elapsed().as_secs_f64() > options.max_solver_time_in_seconds {
            finish(&mut summary, TerminationType::NoConvergence, "maximum solver time reached".into(), cost);
            break;
        }
        if summary.iterations >= options.max_num_iterations {
            finish(
                &mut summary,
                TerminationType::NoConvergence,
                format!("maximum number of iterations reached ({})", options.max_num_iterations),
                cost,
            );
            break;
        }
        if last_step_successful && grad_max <= options.gradient_tolerance {
            finish(
                &mut summary,
                TerminationType::Convergence,
                format!("gradient tolerance reached: {grad_max:e} <= {:e}", options.gradient_tolerance),
                cost,
            );
            break;
        }
        if radius < options.min_trust_region_radius {
            finish(
                &mut summary,
                TerminationType::Convergence,
                format!("minimum trust region radius reached: {radius:e} < {:e}", options.min_trust_region_radius),
                cost,
            );
            break;
        }

        summary.iterations += 1;
        last_step_successful = false;
        // LM step.
        if !reuse_diagonal {
            for (o, &d) in lm_diag.iter_mut().zip(&lin.diag) {
                *o = d.clamp(options.min_lm_diagonal, options.max_lm_diagonal);
            }
        }
        for (o, &d) in d2.iter_mut().zip(&lm_diag) {
            *o = d / radius;
        }
        let ts = Instant::now();
        let solved = solver.solve(&st, &lin, &d2, &mut y);
        summary.time_linear_solve_s += ts.elapsed().as_secs_f64();
        summary.linear_solver_iterations += solver.last_cg_iterations;
        summary.mixed_precision_fallbacks = solver.mixed_fallbacks;
        let model_cost_change = match solved {
            Ok(()) => model_cost_change(&program, &jac, &res, &y),
            Err(SolveFailure::NotPositiveDefinite) | Err(SolveFailure::NonFinite) => f64::NAN,
        };
        if !(model_cost_change > 0.0) {
            consecutive_invalid += 1;
            if consecutive_invalid >= options.max_num_consecutive_invalid_steps {
                finish(
                    &mut summary,
                    TerminationType::Failure,
                    format!(
                        "number of consecutive invalid steps reached max_num_consecutive_invalid_steps ({})",
                        options.max_num_consecutive_invalid_steps
                    ),
                    cost,
                );
                break;
            }
            radius /= decrease_factor;
            decrease_factor *= 2.0;
            reuse_diagonal = true;
            continue;
        }
        consecutive_invalid = 0;
        for i in 0..n {
            delta[i] = y[i] * scale[i];
        }
        program.plus(&x, &delta, &mut x_cand);
        let te = Instant::now();
        let cand_cost = match program.evaluate(problem, &x_cand, Some(&scale), &mut res_cand, None) {
            Ok(c) => c,
            Err(EvalFailure::Residual(_)) => f64::MAX,
            Err(EvalFailure::Loss(l)) => return Err(SolveError::Loss(l)),
        };
        summary.time_evaluate_s += te.elapsed().as_secs_f64();
        // Parameter tolerance.
        let step_norm = norm(&delta);
        let x_norm = variable_norm(&program, &x);
        if step_norm <= options.parameter_tolerance * (x_norm + options.parameter_tolerance) {
            finish(
                &mut summary,
                TerminationType::Convergence,
                format!(
                    "parameter tolerance reached: relative step norm {:e}",
                    step_norm / (x_norm + options.parameter_tolerance)
                ),
                cost,
            );
            break;
        }
        // Function tolerance.
        let cost_change = cost - cand_cost;
        if cost_change.abs() <= options.function_tolerance * cost {
            finish(
                &mut summary,
                TerminationType::Convergence,
                format!("function tolerance reached: |cost change| / cost = {:e}", cost_change.abs() / cost),
                cost,
            );
            break;
        }
        let relative_decrease = cost_change / model_cost_change;
        tracing::debug!(
            iteration = summary.iterations,
            cost,
            cost_change,
            gradient_max_norm = grad_max,
            step_norm,
            relative_decrease,
            radius,
            "LM step"
        );
        if relative_decrease > options.min_relative_decrease {
            // Successful step.
            std::mem::swap(&mut x, &mut x_cand);
            let te = Instant::now();
            match program.evaluate(problem, &x, Some(&scale), &mut res, Some(&mut jac)) {
                Ok(c) => cost = c,
                Err(EvalFailure::Loss(l)) => return Err(SolveError::Loss(l)),
                Err(EvalFailure::Residual(r)) => {
                    // The cost was finite a moment ago, so this cannot happen for a
                    // deterministic cost function; report it as a failure.
                    finish(
                        &mut summary,
                        TerminationType::Failure,
                        format!("residual block {r} failed to evaluate its Jacobian at an accepted point"),
                        cand_cost,
                    );
                    break;
                }
            }
            let tl = Instant::now();
            summary.time_evaluate_s += tl.duration_since(te).as_secs_f64();
            lin.compute(&st, &program, &jac, &res);
            summary.time_linearize_s += tl.elapsed().as_secs_f64();
            grad_max = gradient_max_norm(&program, &x, &lin.g, &scale);
            summary.successful_steps += 1;
            last_step_successful = true;
            let q = 2.0 * relative_decrease - 1.0;
            radius = (radius / (1.0f64 / 3.0).max(1.0 - q * q * q)).min(options.max_trust_region_radius);
            decrease_factor = 2.0;
            reuse_diagonal = false;
        } else {
            radius /= decrease_factor;
            decrease_factor *= 2.0;
            reuse_diagonal = true;
        }
    }
    program.write_back(&x, problem);
    summary.total_time_s = t0.elapsed().as_secs_f64();
    Ok(summary)
}

/// `‖x‖` over the variable blocks' ambient values (Ceres' reduced parameter vector).
fn variable_norm(p: &Program, x: &[f64]) -> f64 {
    (0..p.manifolds.len())
        .filter(|&b| p.free_size[b] > 0)
        .map(|b| p.block_values(x, b).iter().map(|v| v * v).sum::<f64>())
        .sum::<f64>()
        .sqrt()
}

fn norm(v: &[f64]) -> f64 {
    deterministic_sum(v.len(), |i| v[i] * v[i]).sqrt()
}

/// `Σ_{i<n} f(i)` in parallel with a result that does not depend on the thread count or the
/// schedule: fixed chunks of [`SUM_CHUNK`] terms summed in order, then the chunk sums in order.
/// (Rayon's `sum()` associates by its adaptive splitting, which varies from run to run: two runs
/// of the same bundle adjustment could then take different steps.)
pub fn deterministic_sum(n: usize, f: impl Fn(usize) -> f64 + Sync) -> f64 {
    let chunks = n.div_ceil(SUM_CHUNK);
    let parts: Vec<f64> = (0..chunks)
        .into_par_iter()
        .map(|c| {
            let mut s = 0.0;
            for i in c * SUM_CHUNK..((c + 1) * SUM_CHUNK).min(n) {
                s += f(i);
            }
            s
        })
        .collect();
    parts.iter().sum()
}

/// Terms per chunk of [`deterministic_sum`].
pub const SUM_CHUNK: usize = 1024;

/// Multiplies the stored Jacobian's columns by the Jacobi scaling (iteration 0 only).
fn apply_scale_to_jacobian(p: &Program, jac: &mut [f64], scale: &[f64]) {
    let nr = p.num_residual_blocks();
    for r in 0..nr {
        let m = p.res_m[r];
        for s in &p.slots[p.slot_start[r]..p.slot_start[r + 1]] {
            if s.jac_offset == super::program::NONE {
                continue;
            }
            let fs = p.free_size[s.block];
            let fo = p.free_offset[s.block];
            let blk = &mut jac[s.jac_offset..s.jac_offset + m * fs];
            for i in 0..m {
                for k in 0..fs {
                    blk[i * fs + k] *= scale[fo + k];
                }
            }
        }
    }
}

/// `L = −(J y)ᵀ (f + J y / 2)`, in parallel over residual blocks.
fn model_cost_change(p: &Program, jac: &[f64], res: &[f64], y: &[f64]) -> f64 {
    deterministic_sum(p.num_residual_blocks(), |pos| {
        let r = p.order[pos];
        let m = p.res_m[r];
        let mut jy = [0.0f64; 16];
        let mut heap;
        let jy: &mut [f64] = if m <= 16 {
            &mut jy[..m]
        } else {
            heap = vec![0.0; m];
            &mut heap
        };
        for s in &p.slots[p.slot_start[r]..p.slot_start[r + 1]] {
            if s.jac_offset == super::program::NONE {
                continue;
            }
            let fs = p.free_size[s.block];
            let fo = p.free_offset[s.block];
            let blk = &jac[s.jac_offset..s.jac_offset + m * fs];
            for i in 0..m {
                let mut acc = 0.0;
                for k in 0..fs {
                    acc += blk[i * fs + k] * y[fo + k];
                }
                jy[i] += acc;
            }
        }
        let f = &res[p.res_range(r)];
        let mut out = 0.0;
        for i in 0..m {
            out -= jy[i] * (f[i] + 0.5 * jy[i]);
        }
        out
    })
}

/// Ceres' `gradient_max_norm` from the scaled gradient (`g = g_scaled / s`).
fn gradient_max_norm(p: &Program, x: &[f64], g_scaled: &[f64], scale: &[f64]) -> f64 {
    let mut m = 0.0f64;
    let mut tangent = [0.0f64; 16];
    let mut free_unscaled = vec![0.0; 0];
    for b in 0..p.manifolds.len() {
        let fs = p.free_size[b];
        if fs == 0 {
            continue;
        }
        let man = p.manifolds[b];
        let fo = p.free_offset[b];
        let t = man.tangent_size();
        if t > tangent.len() {
            free_unscaled.clear();
            for k in 0..fs {
                free_unscaled.push(g_scaled[fo + k] / scale[fo + k]);
            }
            m = free_unscaled.iter().fold(m, |m, v| m.max(v.abs()));
            continue;
        }
        tangent[..t].iter_mut().for_each(|v| *v = 0.0);
        for (k, &c) in p.free_coords[b].iter().enumerate() {
            tangent[c] = g_scaled[fo + k] / scale[fo + k];
        }
        let xb = p.block_values(x, b);
        let v = match man {
            Manifold::Euclidean(_) => tangent[..t].iter().fold(0.0f64, |m, v| m.max(v.abs())),
            _ => man.ceres_projected_gradient_max_norm(xb, &tangent[..t]),
        };
        m = m.max(v);
    }
    m
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::optim::manifold::quat_to_rotation;
    use crate::optim::problem::CostFunction;

    /// Rotation fitting: r = R(q) a − b for a few vector pairs (a Rotation block, no
    /// eliminated blocks) plus a 1-D Euclidean block with one coordinate held constant.
    struct Align {
        a: [f64; 3],
        b: [f64; 3],
    }
    impl CostFunction for Align {
        fn num_residuals(&self) -> usize {
            3
        }
        fn parameter_manifolds(&self) -> &[Manifold] {
            &[Manifold::Rotation, Manifold::Euclidean(2)]
        }
        fn evaluate(&self, p: &[&[f64]], r: &mut [f64], j: Option<&mut [&mut [f64]]>) -> bool {
            let rot = quat_to_rotation(p[0]);
            let s = p[1][0];
            let ra: Vec<f64> = (0..3).map(|i| (0..3).map(|k| rot[i][k] * self.a[k]).sum()).collect();
            for i in 0..3 {
                r[i] = s * ra[i] - self.b[i];
            }
            if let Some(j) = j {
                // ∂(s R a)/∂ω = −s [R a]×; ∂/∂s = R a; second coordinate unused.
                let u = &ra;
                let jr = [[0.0, u[2], -u[1]], [-u[2], 0.0, u[0]], [u[1], -u[0], 0.0]];
                for i in 0..3 {
                    for k in 0..3 {
                        j[0][i * 3 + k] = s * jr[i][k];
                    }
                    j[1][i * 2] = ra[i];
                    j[1][i * 2 + 1] = 0.0;
                }
            }
            true
        }
    }

    #[test]
    fn solves_rotation_and_scale_without_schur_points() {
        let truth = nalgebra::UnitQuaternion::from_euler_angles(0.4, -0.3, 1.0);
        let mut problem = Problem::new();
        let q = problem.add_parameter_block(&[1.0, 0.0, 0.0, 0.0], Manifold::Rotation).unwrap();
        let s = problem.add_parameter_block(&[1.0, 7.0], Manifold::Euclidean(2)).unwrap();
        problem.set_constant_coordinates(s, &[1]).unwrap();
        for a in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.5], [0.3, -0.2, 1.0], [1.0, 1.0, 1.0]] {
            let b = truth * nalgebra::Vector3::from(a) * 2.5;
            problem.add_residual_block(Arc::new(Align { a, b: [b.x, b.y, b.z] }), None, &[q, s]).unwrap();
        }
        for kind in [LinearSolverKind::DenseSchur, LinearSolverKind::SparseSchur, LinearSolverKind::IterativeSchur] {
            let mut p =
                Problem { blocks: problem.blocks.clone(), losses: problem.losses.clone(), residuals: Vec::new() };
            for r in &problem.residuals {
                p.add_residual_block(r.cost.clone(), r.loss, &r.blocks).unwrap();
            }
            let opts = SolverOptions { linear_solver: LinearSolverChoice::Fixed(kind), ..SolverOptions::default() };
            let summary = solve(&mut p, &opts).unwrap();
            assert_eq!(summary.termination, TerminationType::Convergence, "{kind:?}: {}", summary.message);
            assert!(summary.final_cost < 1e-16, "{kind:?}: {summary:?}");
            let got = p.values(q);
            let gq =
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(got[0], got[1], got[2], got[3]));
            assert!(gq.angle_to(&truth) < 1e-8);
            assert!((p.values(s)[0] - 2.5).abs() < 1e-8);
            assert_eq!(p.values(s)[1], 7.0, "constant coordinate moved");
        }
    }

    #[test]
    fn max_iterations_is_no_convergence() {
        let mut problem = Problem::new();
        let q = problem.add_parameter_block(&[1.0, 0.0, 0.0, 0.0], Manifold::Rotation).unwrap();
        let s = problem.add_parameter_block(&[1.0, 0.0], Manifold::Euclidean(2)).unwrap();
        problem.add_residual_block(Arc::new(Align { a: [1.0, 0.0, 0.0], b: [0.0, 3.0, 0.0] }), None, &[q, s]).unwrap();
        let opts = SolverOptions {
            max_num_iterations: 1,
            gradient_tolerance: 0.0,
            function_tolerance: 0.0,
            ..Default::default()
        };
        let summary = solve(&mut problem, &opts).unwrap();
        assert_eq!(summary.termination, TerminationType::NoConvergence);
        assert_eq!(summary.iterations, 1);
        assert!(summary.final_cost <= summary.initial_cost);
    }
}
