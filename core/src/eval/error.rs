//! Why an evaluation could not be computed.

/// Which of the two models a problem was found in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    GroundTruth,
    Estimate,
}

impl std::fmt::Display for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Model::GroundTruth => "ground-truth model",
            Model::Estimate => "estimated model",
        })
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    /// Images are matched by name, so a name must not occur twice in one model.
    #[error(
        "{model}: image name '{name}' occurs twice (image ids {first_id} and {second_id}); images are matched by name"
    )]
    DuplicateImageName { model: Model, name: String, first_id: u32, second_id: u32 },
    #[error("{model}: image {image_id} ('{name}') has a non-finite pose")]
    NonFinitePose { model: Model, image_id: u32, name: String },
    #[error("ground-truth model has {registered} registered image(s); at least 2 are needed to form a pair")]
    TooFewGroundTruthImages { registered: usize },
    #[error("threshold #{index} ({value}°) is not a finite positive angle")]
    InvalidThreshold { index: usize, value: f64 },
    #[error("threshold #{index} ({value}°) is given twice")]
    DuplicateThreshold { index: usize, value: f64 },
    /// VGGT's `calculate_auc_np` takes an integer `max_threshold` (its bins are 1° wide).
    #[error("threshold #{index} ({value}°) is not a whole number of degrees, which the vggt protocol requires (1° histogram bins)")]
    NonIntegerThreshold { index: usize, value: f64 },
    #[error("unknown evaluation protocol '{0}' (expected one of: colmap, colmap-step, vggt, gluemap-ref)")]
    UnknownProtocol(String),
}
