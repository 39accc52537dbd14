//! Triangulated 3D points and their tracks.

use nalgebra::Vector3;

use super::image::{ImageId, Point2DIdx};

/// COLMAP's `point3D_t`.
pub type Point3DId = u64;

/// One observation of a 3D point: the image and the index of the 2D point inside it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TrackElement {
    pub image_id: ImageId,
    pub point2d_idx: Point2DIdx,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Point3D {
    pub xyz: Vector3<f64>,
    pub color: [u8; 3],
    /// Mean reprojection error in pixels (COLMAP's `error`); -1 when unknown.
    pub error: f64,
    pub track: Vec<TrackElement>,
}
