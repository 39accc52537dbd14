//! Pose-error metrics and AUC (implemented in the evaluation work package).
