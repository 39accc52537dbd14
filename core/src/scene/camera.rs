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

    /// COLMAP's `Camera::HasBogusParams`: a principal point outside the image, a focal length
    /// whose ratio to `max(width, height)` is outside `[min_focal_length_ratio,
    /// max_focal_length_ratio]`, or an extra (distortion) parameter with `|k| > max_extra_param`.
    /// COLMAP's mappers use 0.1, 10 and 1 and drop the images of such a camera.
    pub fn has_bogus_params(
        &self,
        min_focal_length_ratio: f64,
        max_focal_length_ratio: f64,
        max_extra_param: f64,
    ) -> bool {
        let [cx, cy] = self.principal_point();
        let pp_outside = !(0.0..=self.width as f64).contains(&cx) || !(0.0..=self.height as f64).contains(&cy);
        let max_size = self.width.max(self.height) as f64;
        let focal_bogus = self.model.focal_length_idxs().iter().any(|&i| {
            let ratio = self.params[i] / max_size;
            !(min_focal_length_ratio..=max_focal_length_ratio).contains(&ratio)
        });
        let extra_bogus = self.model.extra_params_idxs().any(|i| !(self.params[i].abs() <= max_extra_param));
        pp_outside || focal_bogus || extra_bogus
    }

    /// Parameters as COLMAP prints them: comma-separated, full precision.
    pub fn params_to_string(&self) -> String {
        self.params.iter().map(|p| format!("{p}")).collect::<Vec<_>>().join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bogus_parameters_are_colmaps() {
        let ok = Camera::new(1, CameraModelId::SimpleRadial, 1000.0, 1000, 750);
        assert!(!ok.has_bogus_params(0.1, 10.0, 1.0));
        let with = |i: usize, v: f64| {
            let mut c = ok.clone();
            c.params[i] = v;
            c
        };
        // Focal ratio to the longer side (1000 px): 0.1 and 10 are still fine, beyond is bogus.
        assert!(!with(0, 100.0).has_bogus_params(0.1, 10.0, 1.0));
        assert!(!with(0, 10_000.0).has_bogus_params(0.1, 10.0, 1.0));
        assert!(with(0, 99.0).has_bogus_params(0.1, 10.0, 1.0));
        assert!(with(0, 1_237_689.6).has_bogus_params(0.1, 10.0, 1.0));
        // Principal point outside the image; a radial coefficient above 1; NaN never passes.
        assert!(with(1, -1.0).has_bogus_params(0.1, 10.0, 1.0));
        assert!(with(2, 751.0).has_bogus_params(0.1, 10.0, 1.0));
        assert!(with(3, -1.2).has_bogus_params(0.1, 10.0, 1.0));
        assert!(!with(3, -0.9).has_bogus_params(0.1, 10.0, 1.0));
        assert!(with(3, f64::NAN).has_bogus_params(0.1, 10.0, 1.0));
        // Each focal of a two-focal model counts.
        let mut pinhole = Camera::new(2, CameraModelId::Pinhole, 1000.0, 1000, 750);
        assert!(!pinhole.has_bogus_params(0.1, 10.0, 1.0));
        pinhole.params[1] = 20_000.0;
        assert!(pinhole.has_bogus_params(0.1, 10.0, 1.0));
    }
}
