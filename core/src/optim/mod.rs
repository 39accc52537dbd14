//! Nonlinear least squares: robust losses, a sparse problem with manifolds, a
//! Levenberg–Marquardt solver with Schur-complement linear algebra (Ceres semantics), and
//! bundle adjustment on a [`crate::scene::Reconstruction`].
//!
//! * [`loss`]: robust losses `ρ(s)` (Ceres semantics).
//! * [`manifold`]: parameter-block manifolds (Euclidean, rotation, pose) and `x ⊞ δ`.
//! * [`problem`]: parameter blocks (constant, partly constant, eliminated), residual blocks
//!   with analytic Jacobians ([`CostFunction`]) and one loss each.
//! * [`lm`]: the Levenberg–Marquardt minimizer ([`solve`]) — Ceres' trust-region control,
//!   Jacobi scaling, Triggs-corrected robust residuals, Ceres' termination rules.
//! * [`schur`]: the Schur-complement linear solvers (dense / sparse Cholesky, PCG).
//! * [`reprojection`]: reprojection residuals for every camera model (standard and virtual).
//! * [`bundle_adjustment`]: [`bundle_adjust`] on a reconstruction with COLMAP's options.
//! * [`point_refinement`]: points re-estimated with poses and cameras fixed (the short tracks a
//!   bundle adjustment left out).

pub mod bundle_adjustment;
pub mod lm;
pub mod loss;
pub mod manifold;
pub mod point_refinement;
pub mod problem;
mod program;
pub mod reprojection;
pub mod schur;

pub use bundle_adjustment::{
    bundle_adjust, bundle_adjust_with_virtual, BaError, BaSummary, BundleAdjustmentOptions, Gauge,
    IntrinsicsRefinement, LinearSolverSelection, VirtualObservation, VirtualTrack,
};
pub use lm::{solve, LinearSolverChoice, SolveError, SolverOptions, SolverSummary, TerminationType};
pub use loss::{BuiltinLoss, LossError, LossKind, RobustLoss, ScaledLoss, ALL_LOSS_KINDS};
pub use manifold::Manifold;
pub use problem::{BlockId, CostFunction, Problem, ProblemError};
pub use schur::LinearSolverKind;
