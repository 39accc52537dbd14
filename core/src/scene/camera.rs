//! A physical camera: a model, an image size and the model's parameters.
//!
//! # Pixel convention (the one place it is stated)
//!
//! gluemap uses COLMAP's convention everywhere: pixel coordinates are continuous, the
//! top-left corner of the image is `(0, 0)`, and the **centre of the top-left pixel is
//! `(0.5, 0.5)`**. A pixel with integer index `(col, row)` covers
//! `[col, col + 1) × [row, row + 1)`. Code that converts from an integer-index convention
//! (OpenCV keypoints, array indices) must go through [`pixel_center_from_index`] and
//! [`index_from_pixel`], never add 0.5 by hand.

use super::camera_model::CameraModelId;

/// COLMAP's `camera_t`.
pub type CameraId = u32;

/// The continuous COLMAP coordinate of the centre of pixel `(col, row)`: `(col + 0.5, row + 0.5)`.
#[inline]
pub fn pixel_center_from_index(col: f64, row: f64) -> [f64; 2] {
    [col + 0.5, row + 0.5]
}

/// The (fractional) integer-index coordinate of a COLMAP pixel coordinate: `(x − 0.5, y − 0.5)`.
#[inline]
pub fn index_from_pixel(x: f64, y: f64) -> [f64; 2] {
    [x - 0.5, y - 0.5]
}

#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    pub camera_id: CameraId,
    pub model: CameraModelId,
    pub width: u64,
    pub height: u64,
    /// Parameters in COLMAP's order for `model` (see [`CameraModelId::param_names`]).
    pub params: Vec<f64>,
    /// Whether the focal length came from a prior (EXIF, user) rather than a guess.
    /// Stored in the COLMAP database only; sparse models do not keep it.
    pub has_prior_focal_length: bool,
}

impl Camera {
    /// A camera with COLMAP's default parameters for `model`.
    pub fn new(camera_id: CameraId, model: CameraModelId, focal_length: f64, width: u64, height: u64) -> Self {
        Self {
            camera_id,
            model,
            width,
            height,
            params: model.default_params(focal_length, width, height),
            has_prior_focal_length: false,
        }
    }

    /// Checks the parameter count and that every value is finite.
    pub fn validate(&self) -> Result<(), String> {
        if self.params.len() != self.model.num_params() {
            return Err(format!(
                "camera {} ({}) has {} parameters, the model needs {}",
                self.camera_id,
                self.model,
                self.params.len(),
                self.model.num_params()
            ));
        }
        if let Some(i) = self.params.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "camera {} parameter {} ({}) is not finite",
                self.camera_id,
                i,
                self.model.param_names()[i]
            ));
        }
        Ok(())
    }

    /// Mean focal length in pixels.
    pub fn mean_focal_length(&self) -> f64 {
        let idx = self.model.focal_length_idxs();
        idx.iter().map(|&i| self.params[i]).sum::<f64>() / idx.len() as f64
    }

    pub fn principal_point(&self) -> [f64; 2] {
        let [cx, cy] = self.model.principal_point_idxs();
        [self.params[cx], self.params[cy]]
    }

    /// Parameters as COLMAP prints them: comma-separated, full precision.
    pub fn params_to_string(&self) -> String {
        self.params.iter().map(|p| format!("{p}")).collect::<Vec<_>>().join(", ")
    }
}
