//! Nonlinear least squares: robust losses, a sparse problem with manifolds, a
//! Levenberg–Marquardt solver with Schur-complement linear algebra (Ceres semantics), and
//! bundle adjustment on a [`crate::scene::Reconstruction`].

pub mod bundle_adjustment;
pub mod lm;
pub mod loss;
pub mod manifold;
mod program;
pub mod problem;
pub mod reprojection;
pub mod schur;

pub use loss::{BuiltinLoss, LossError, LossKind, RobustLoss, ALL_LOSS_KINDS};
pub use lm::{solve, LinearSolverChoice, SolveError, SolverOptions, SolverSummary, TerminationType};
pub use manifold::Manifold;
pub use problem::{BlockId, CostFunction, Problem, ProblemError};
pub use schur::LinearSolverKind;
