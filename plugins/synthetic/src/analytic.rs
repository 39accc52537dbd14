//! Ground truth from a `gluemap_synth::SynthScene`: analytic depth by ray casting, at any
//! resolution, and the scene's symmetries.

use std::path::PathBuf;

use gluemap_core::scene::{ImageId, Reconstruction, Rigid3};
use gluemap_synth::SynthScene;

use crate::source::GroundTruthSource;
use crate::SyntheticError;

/// Ground truth from a synthetic scene: depth is ray-cast on demand, at any resolution.
#[derive(Debug, Clone)]
pub struct AnalyticSource {
    pub scene: SynthScene,
}

impl GroundTruthSource for AnalyticSource {
    fn reconstruction(&self) -> &Reconstruction {
        &self.scene.reconstruction
    }
    fn symmetries(&self) -> &[Rigid3] {
        &self.scene.symmetries
    }
    fn depth(&self, image_id: ImageId, width: u32, height: u32) -> Result<Vec<f32>, SyntheticError> {
        self.scene
            .try_render_depth(image_id, width, height)
            .map_err(|e| SyntheticError::BadOption(format!("{}: {e}", self.describe())))
    }
    fn describe(&self) -> String {
        format!("synthetic scene '{}' ({} images)", self.scene.options.kind, self.scene.reconstruction.images.len())
    }
    fn path(&self) -> PathBuf {
        PathBuf::from(format!("<synthetic scene {}>", self.scene.options.kind))
    }
}
