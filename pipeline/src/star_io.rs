//! The cached form of one star's local reconstruction (`<out>/cache/local/stars/<centre>.json`).
//!
//! Poses as COLMAP stores them (`qw qx qy qz`, `tx ty tz`); floats in serde_json's shortest
//! round-trip form, so a star read back is bit-identical to the one written (a resumed run
//! merges exactly what an uninterrupted one does). Dense depth is not cached: the local stage
//! turns it into covisibility weights (the members' `overlap`) and virtual points
//! (`crate::star_depth`), which are.

use gluemap_core::pipeline::stages::{Star, StarMember, StarReconstruction, Track2D};
use gluemap_core::scene::Rigid3;
use nalgebra::Vector3;

use crate::star_depth::LocalStarResult;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CachedMember {
    pub image_id: u32,
    pub camera_id: u32,
    pub q_wxyz: [f64; 4],
    pub t: [f64; 3],
    pub focal_length: f64,
    pub overlap: f64,
    pub triangulation_angle_deg: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CachedStar {
    /// The star as asked (centre first).
    pub star: Vec<u32>,
    /// The members the backend reconstructed.
    pub members: Vec<CachedMember>,
    /// Virtual points (centre camera frame, star units).
    #[serde(default)]
    pub virtual_points: Vec<[f64; 3]>,
    /// Whether the overlaps are the depth covisibility.
    #[serde(default)]
    pub depth_covisibility: bool,
    /// Deep tracks: per track, `(image, [x, y])` (COLMAP pixels), the query first.
    #[serde(default)]
    pub deep_tracks: Vec<Vec<(u32, [f64; 2])>>,
}

impl CachedStar {
    pub fn from_result(result: &LocalStarResult) -> Self {
        Self {
            virtual_points: result.virtual_points.iter().map(|p| [p.x, p.y, p.z]).collect(),
            depth_covisibility: result.depth_covisibility,
            deep_tracks: result
                .deep_tracks
                .iter()
                .map(|t| t.observations.iter().map(|(id, xy)| (*id, [xy.x, xy.y])).collect())
                .collect(),
            ..Self::from_reconstruction(&result.reconstruction)
        }
    }

    pub fn to_result(&self) -> LocalStarResult {
        LocalStarResult {
            reconstruction: self.to_reconstruction(),
            virtual_points: self.virtual_points.iter().map(|p| Vector3::new(p[0], p[1], p[2])).collect(),
            depth_covisibility: self.depth_covisibility,
            deep_tracks: self
                .deep_tracks
                .iter()
                .map(|t| Track2D {
                    observations: t.iter().map(|(id, xy)| (*id, nalgebra::Vector2::new(xy[0], xy[1]))).collect(),
                })
                .collect(),
        }
    }

    pub fn from_reconstruction(rec: &StarReconstruction) -> Self {
        Self {
            virtual_points: Vec::new(),
            depth_covisibility: false,
            deep_tracks: Vec::new(),
            star: rec.star.members.clone(),
            members: rec
                .members
                .iter()
                .map(|m| CachedMember {
                    image_id: m.image_id,
                    camera_id: m.camera_id,
                    q_wxyz: m.cam_from_star.quat_wxyz(),
                    t: m.cam_from_star.translation_array(),
                    focal_length: m.focal_length,
                    overlap: m.overlap,
                    triangulation_angle_deg: m.triangulation_angle_deg,
                })
                .collect(),
        }
    }

    pub fn to_reconstruction(&self) -> StarReconstruction {
        StarReconstruction {
            star: Star { members: self.star.clone() },
            members: self
                .members
                .iter()
                .map(|m| StarMember {
                    image_id: m.image_id,
                    camera_id: m.camera_id,
                    cam_from_star: Rigid3::from_colmap(m.q_wxyz, m.t),
                    focal_length: m.focal_length,
                    overlap: m.overlap,
                    triangulation_angle_deg: m.triangulation_angle_deg,
                    depth: None,
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn stars_round_trip_bit_for_bit() {
        let pose = Rigid3::new(UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3), Vector3::new(0.1, 1.0 / 3.0, -2.0));
        let rec = StarReconstruction {
            star: Star { members: vec![3, 1, 2] },
            members: vec![StarMember {
                image_id: 1,
                camera_id: 1,
                cam_from_star: pose,
                focal_length: 1234.5678,
                overlap: 0.1 + 0.2,
                triangulation_angle_deg: Some(std::f64::consts::PI),
                depth: None,
            }],
        };
        let text = serde_json::to_string(&CachedStar::from_reconstruction(&rec)).unwrap();
        let back: CachedStar = serde_json::from_str(&text).unwrap();
        assert_eq!(back.to_reconstruction(), rec);
        let result = LocalStarResult {
            reconstruction: rec,
            virtual_points: vec![Vector3::new(0.1, 1.0 / 7.0, 3.0e-9)],
            depth_covisibility: true,
            deep_tracks: vec![Track2D {
                observations: vec![(3, nalgebra::Vector2::new(0.5, 1.0 / 3.0)), (1, nalgebra::Vector2::new(7.25, 8.0))],
            }],
        };
        let text = serde_json::to_string(&CachedStar::from_result(&result)).unwrap();
        let back: CachedStar = serde_json::from_str(&text).unwrap();
        assert_eq!(back.to_result(), result);
    }
}
