//! An image: its name, camera, frame and 2D observations.

use nalgebra::Vector2;

use super::camera::CameraId;
use super::point3d::Point3DId;
use super::rig::FrameId;

/// COLMAP's `image_t`.
pub type ImageId = u32;

/// COLMAP's `point2D_t` (index of a keypoint inside its image).
pub type Point2DIdx = u32;

/// A 2D observation in COLMAP pixel coordinates (see [`super::camera`] for the convention).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point2D {
    pub xy: Vector2<f64>,
    /// The 3D point this observation belongs to, if triangulated.
    pub point3d_id: Option<Point3DId>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub image_id: ImageId,
    /// Path relative to the image folder, `/`-separated, as COLMAP stores it.
    pub name: String,
    pub camera_id: CameraId,
    /// The frame this image belongs to (COLMAP 4.x); its pose is the frame's.
    pub frame_id: FrameId,
    pub points2d: Vec<Point2D>,
}

impl Image {
    pub fn num_points3d(&self) -> usize {
        self.points2d.iter().filter(|p| p.point3d_id.is_some()).count()
    }
}
