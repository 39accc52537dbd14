//! Why a star cannot be reconstructed (bad input, not "nothing registered": a star where no
//! member registers is a valid result holding only the centre).

use gluemap_core::pipeline::stages::StageError;
use gluemap_core::scene::{CameraId, ImageId};

/// Stage name used in [`StageError::Failed`].
pub const STAGE: &str = "classical local reconstruction";

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StarError {
    #[error("the star has no members (no centre image)")]
    Empty,
    #[error("star centred on image {centre}: image {image} is not in the correspondence graph")]
    UnknownImage { centre: ImageId, image: ImageId },
    #[error("star centred on image {centre}: camera {camera} of image {image} is not in the correspondence graph")]
    UnknownCamera { centre: ImageId, image: ImageId, camera: CameraId },
    #[error("star centred on image {centre}: local bundle adjustment failed: {message}")]
    BundleAdjustment { centre: ImageId, message: String },
}

impl From<StarError> for StageError {
    fn from(e: StarError) -> Self {
        StageError::Failed { stage: STAGE, message: e.to_string() }
    }
}
