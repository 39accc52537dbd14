//! Nonlinear least squares: robust losses (and, later, the LM / Schur bundle adjuster).

pub mod loss;

pub use loss::{BuiltinLoss, LossError, LossKind, RobustLoss, ALL_LOSS_KINDS};
