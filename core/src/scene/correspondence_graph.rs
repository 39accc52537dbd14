//! The front end's output as the mapping stages see it (COLMAP's `DatabaseCache` +
//! `CorrespondenceGraph`): cameras, images with their keypoints, and the verified two-view
//! geometry of every matched pair.
//!
//! Built once by the pipeline from the COLMAP database and shared read-only (`Arc`) by the
//! classical local reconstructor (stars from verified geometries) and the global refinement
//! (SIFT tracks from inlier matches), so neither re-reads the database.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector2};

use super::{Camera, CameraId, ImageId, Rigid3};
use crate::geometry::config::TwoViewGeometryConfig;
use crate::pipeline::stages::ImagePair;

/// One image: its name, camera and keypoint positions (COLMAP pixels, see [`super::camera`]).
#[derive(Debug, Clone, PartialEq)]
pub struct GraphImage {
    pub image_id: ImageId,
    /// Name relative to the image folder.
    pub name: String,
    pub camera_id: CameraId,
    /// Keypoint `k` of the image is `keypoints[k]`; match indices refer to this order.
    pub keypoints: Vec<Vector2<f64>>,
}

/// The verified relation of an image pair `first → second` (COLMAP's `TwoViewGeometry`).
#[derive(Debug, Clone, PartialEq)]
pub struct PairGeometry {
    pub config: TwoViewGeometryConfig,
    /// Putative matches before verification.
    pub num_matches: usize,
    /// Inlier matches `[keypoint in first, keypoint in second]`.
    pub inlier_matches: Vec<[u32; 2]>,
    /// `cam_second_from_cam_first` with a unit translation, when the verification produced one.
    pub cam2_from_cam1: Option<Rigid3>,
    /// Pair score in [0, 1] from the pair-scorer slot (paper §3.1); 0 until scored.
    pub score: f64,
    /// The verified fundamental matrix (`x_secondᵀ F x_first = 0`, pixels) when the database
    /// stores one; view-graph calibration reads the focal lengths from it.
    pub fundamental: Option<Matrix3<f64>>,
}

/// Cameras, images and verified pairs (only pairs with at least one inlier match are kept).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CorrespondenceGraph {
    pub cameras: BTreeMap<CameraId, Camera>,
    pub images: BTreeMap<ImageId, GraphImage>,
    pub pairs: BTreeMap<ImagePair, PairGeometry>,
}

impl CorrespondenceGraph {
    /// The geometry of the pair `(a, b)` in either order, with a flag telling whether it is stored
    /// as `b → a` (then matches are `[idx in b, idx in a]` and the pose is `cam_a_from_cam_b`).
    pub fn pair(&self, a: ImageId, b: ImageId) -> Option<(&PairGeometry, bool)> {
        self.pairs.get(&ImagePair::new(a, b)).map(|g| (g, a > b))
    }

    /// `cam_b_from_cam_a` of a verified pair, when known.
    pub fn relative_pose(&self, a: ImageId, b: ImageId) -> Option<Rigid3> {
        let (g, swapped) = self.pair(a, b)?;
        let pose = g.cam2_from_cam1?;
        Some(if swapped { pose.inverse() } else { pose })
    }

    /// Inlier matches of `(a, b)` as `[idx in a, idx in b]`, in either stored order.
    pub fn matches(&self, a: ImageId, b: ImageId) -> Vec<[u32; 2]> {
        match self.pair(a, b) {
            Some((g, false)) => g.inlier_matches.clone(),
            Some((g, true)) => g.inlier_matches.iter().map(|m| [m[1], m[0]]).collect(),
            None => Vec::new(),
        }
    }

    /// The verified neighbours of every image (pairs with ≥ `min_inliers` inliers), ascending.
    pub fn neighbors(&self, min_inliers: usize) -> BTreeMap<ImageId, Vec<ImageId>> {
        let mut out: BTreeMap<ImageId, Vec<ImageId>> = self.images.keys().map(|&id| (id, Vec::new())).collect();
        for (pair, g) in &self.pairs {
            if g.inlier_matches.len() >= min_inliers {
                out.entry(pair.first).or_default().push(pair.second);
                out.entry(pair.second).or_default().push(pair.first);
            }
        }
        for v in out.values_mut() {
            v.sort_unstable();
        }
        out
    }

    /// The camera of an image.
    pub fn camera_of(&self, image_id: ImageId) -> Option<&Camera> {
        self.images.get(&image_id).and_then(|im| self.cameras.get(&im.camera_id))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::CameraModelId;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn pair_lookup_in_either_order() {
        let mut g = CorrespondenceGraph::default();
        g.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 100.0, 64, 48));
        for id in [1, 2] {
            g.images
                .insert(id, GraphImage { image_id: id, name: format!("{id}.png"), camera_id: 1, keypoints: vec![] });
        }
        let pose = Rigid3::new(UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0), Vector3::new(1.0, 0.0, 0.0));
        g.pairs.insert(
            ImagePair::new(1, 2),
            PairGeometry {
                config: TwoViewGeometryConfig::Calibrated,
                num_matches: 3,
                inlier_matches: vec![[0, 5], [1, 6]],
                cam2_from_cam1: Some(pose),
                score: 0.0,
                fundamental: None,
            },
        );
        assert_eq!(g.matches(2, 1), vec![[5, 0], [6, 1]]);
        let back = g.relative_pose(2, 1).unwrap() * g.relative_pose(1, 2).unwrap();
        assert!(back.translation.norm() < 1e-12 && back.rotation.angle() < 1e-12);
        assert_eq!(g.neighbors(2)[&1], vec![2]);
        assert!(g.neighbors(3)[&1].is_empty());
    }
}
