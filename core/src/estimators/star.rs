//! Local star reconstructions as the global merge sees them (paper §3.2: `S_l`, centre first).
//!
//! A [`LocalStar`] holds, for the centre and each neighbour, its pose `cam_from_star` in the
//! star's own frame and units (the frame need not be the centre's camera: everything here
//! re-bases on the centre), its overlap weight `o` with the centre, optional inferred
//! intrinsics and an optional median triangulation angle. Optional star-local 3D points let the
//! triangulation angle be computed as the reference does (reference-notes.md §11.4).
//! [`StarSet`] adds the image names and cameras needed to write global models.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::Vector3;

use super::intrinsics_averaging::IntrinsicsSample;
use super::EstimatorError;
use crate::pipeline::stages::StarReconstruction;
use crate::scene::{Camera, CameraId, ImageId, Rigid3};

/// An image of the star set.
#[derive(Debug, Clone, PartialEq)]
pub struct StarImage {
    pub image_id: ImageId,
    /// Name relative to the image folder (matches ground truth by name in evaluation).
    pub name: String,
    pub camera_id: CameraId,
}

/// One image of a star.
#[derive(Debug, Clone, PartialEq)]
pub struct StarView {
    pub image_id: ImageId,
    /// The image's pose in the star frame, star units.
    pub cam_from_star: Rigid3,
    /// Overlap weight `o` with the centre, ≥ 0 (ignored for the centre; 0 disables the edge).
    pub overlap: f64,
    /// Intrinsics inferred in this star, if any.
    pub intrinsics: Option<IntrinsicsSample>,
    /// Median triangulation angle (degrees) between this image and the centre, if known;
    /// otherwise computed from [`LocalStar::points`] when there are any.
    pub triangulation_angle_deg: Option<f64>,
}

/// A local reconstruction: views (centre first) and optional 3D points, in the star frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LocalStar {
    pub views: Vec<StarView>,
    pub points: Vec<Vector3<f64>>,
}

/// A set of stars over a common set of images and cameras.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StarSet {
    pub cameras: BTreeMap<CameraId, Camera>,
    pub images: BTreeMap<ImageId, StarImage>,
    pub stars: Vec<LocalStar>,
}

impl LocalStar {
    pub fn center_id(&self) -> Option<ImageId> {
        self.views.first().map(|v| v.image_id)
    }

    /// `cam_k_from_cam_centre` of view `k` (the relative pose of the edge centre → k).
    pub fn member_from_center(&self, k: usize) -> Rigid3 {
        self.views[k].cam_from_star * self.views[0].cam_from_star.inverse()
    }

    /// The centre of view `k` in the centre camera's frame, star units.
    pub fn position_in_center_frame(&self, k: usize) -> Vector3<f64> {
        self.member_from_center(k).center()
    }

    /// Median triangulation angle (degrees) of view `k` with the centre: the explicit value, or
    /// over the star's points `p` (centre frame) the angle between `p` and `p − c_k`
    /// (reference-notes.md §11.4); None when neither is available.
    pub fn triangulation_angle_deg(&self, k: usize) -> Option<f64> {
        if let Some(a) = self.views[k].triangulation_angle_deg {
            return Some(a);
        }
        if self.points.is_empty() {
            return None;
        }
        let center_from_star = self.views[0].cam_from_star;
        let ck = self.position_in_center_frame(k);
        let mut angles: Vec<f64> = self
            .points
            .iter()
            .filter_map(|p| {
                let p = center_from_star.transform_point(p);
                let (a, b) = (p.norm(), (p - ck).norm());
                if a > 0.0 && b > 0.0 {
                    Some((p.dot(&(p - ck)) / (a * b)).clamp(-1.0, 1.0).acos().to_degrees())
                } else {
                    None
                }
            })
            .collect();
        if angles.is_empty() {
            return None;
        }
        angles.sort_by(|a, b| a.total_cmp(b));
        Some(angles[(angles.len() - 1) / 2])
    }

    /// From a pipeline star reconstruction (`focal_length` becomes an `fx = fy` sample).
    pub fn from_reconstruction(rec: &StarReconstruction) -> Self {
        Self {
            views: rec
                .members
                .iter()
                .map(|m| StarView {
                    image_id: m.image_id,
                    cam_from_star: m.cam_from_star,
                    overlap: m.overlap,
                    intrinsics: (m.focal_length.is_finite() && m.focal_length > 0.0).then_some(IntrinsicsSample {
                        fx: m.focal_length,
                        fy: m.focal_length,
                        principal_point: None,
                    }),
                    triangulation_angle_deg: m.triangulation_angle_deg,
                })
                .collect(),
            points: Vec::new(),
        }
    }
}

impl StarSet {
    /// Checks every star: non-empty, images known and unique within the star, finite poses,
    /// overlaps finite and ≥ 0, cameras of all images known. Names the star and view.
    pub fn validate(&self) -> Result<(), EstimatorError> {
        for im in self.images.values() {
            if !self.cameras.contains_key(&im.camera_id) {
                return Err(EstimatorError::InvalidInput(format!(
                    "image {} ({}) refers to missing camera {}",
                    im.image_id, im.name, im.camera_id
                )));
            }
        }
        for (l, star) in self.stars.iter().enumerate() {
            if star.views.is_empty() {
                return Err(EstimatorError::InvalidInput(format!("star {l} has no images")));
            }
            let mut seen = BTreeSet::new();
            for (k, v) in star.views.iter().enumerate() {
                if !self.images.contains_key(&v.image_id) {
                    return Err(EstimatorError::InvalidInput(format!(
                        "star {l} view {k}: unknown image id {}",
                        v.image_id
                    )));
                }
                if !seen.insert(v.image_id) {
                    return Err(EstimatorError::InvalidInput(format!(
                        "star {l} view {k}: image {} appears twice",
                        v.image_id
                    )));
                }
                if !v.cam_from_star.is_finite() || (v.cam_from_star.rotation.norm() - 1.0).abs() > 1e-6 {
                    return Err(EstimatorError::InvalidInput(format!(
                        "star {l} view {k} (image {}): pose is not finite or not a unit quaternion",
                        v.image_id
                    )));
                }
                if !v.overlap.is_finite() || v.overlap < 0.0 {
                    return Err(EstimatorError::InvalidInput(format!(
                        "star {l} view {k} (image {}): overlap {} is not a finite number ≥ 0",
                        v.image_id, v.overlap
                    )));
                }
                if let Some(a) = v.triangulation_angle_deg {
                    if !a.is_finite() || a < 0.0 {
                        return Err(EstimatorError::InvalidInput(format!(
                            "star {l} view {k} (image {}): triangulation angle {a} is not a finite number ≥ 0",
                            v.image_id
                        )));
                    }
                }
            }
            if let Some(p) = star.points.iter().position(|p| !p.iter().all(|x| x.is_finite())) {
                return Err(EstimatorError::InvalidInput(format!("star {l}: point {p} is not finite")));
            }
        }
        Ok(())
    }

    /// Number of centre → member edges over all stars.
    pub fn num_edges(&self) -> usize {
        self.stars.iter().map(|s| s.views.len().saturating_sub(1)).sum()
    }

    /// The paper's edge filter (§3.2: "edges with small o are filtered unless removing them
    /// disconnects the view graph"): every centre → member edge with overlap below
    /// `min_overlap` gets overlap 0 (the averaging ignores it) unless it is an edge of the
    /// maximum spanning forest of the overlaps over the images — so the components of the graph
    /// of all edges stay as they were. An edge of overlap 0 that the forest needs (the only
    /// link between two parts) is revived at `REVIVED_OVERLAP` (the reference's `+0.01`,
    /// reference-notes.md §9). Returns the counts.
    pub fn filter_low_overlap_edges(&mut self, min_overlap: f64) -> OverlapFilterStats {
        let index: BTreeMap<ImageId, usize> = self.images.keys().enumerate().map(|(i, &id)| (id, i)).collect();
        let mut edges = Vec::new();
        for (l, star) in self.stars.iter().enumerate() {
            let Some(&a) = star.views.first().and_then(|v| index.get(&v.image_id)) else { continue };
            for (k, v) in star.views.iter().enumerate().skip(1) {
                if let Some(&b) = index.get(&v.image_id) {
                    edges.push((l, k, super::graph::WeightedEdge { a, b, weight: v.overlap, id: edges.len() }));
                }
            }
        }
        let weighted: Vec<_> = edges.iter().map(|e| e.2).collect();
        let tree: BTreeSet<usize> = super::graph::maximum_spanning_forest(index.len(), &weighted).into_iter().collect();
        let mut stats = OverlapFilterStats { edges: edges.len(), ..Default::default() };
        for (l, k, e) in &edges {
            let v = &mut self.stars[*l].views[*k];
            if tree.contains(&e.id) {
                if v.overlap <= 0.0 {
                    v.overlap = REVIVED_OVERLAP;
                    stats.revived += 1;
                } else if v.overlap < min_overlap {
                    stats.kept_for_connectivity += 1;
                }
            } else if v.overlap > 0.0 && v.overlap < min_overlap {
                v.overlap = 0.0;
                stats.removed += 1;
            }
        }
        stats
    }
}

/// The overlap an edge the graph cannot do without gets when it had none (reference: `+0.01`).
pub const REVIVED_OVERLAP: f64 = 0.01;

/// Counts of [`StarSet::filter_low_overlap_edges`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OverlapFilterStats {
    pub edges: usize,
    /// Edges below the threshold set to 0.
    pub removed: usize,
    /// Edges below the threshold kept because the spanning forest needs them.
    pub kept_for_connectivity: usize,
    /// Edges of overlap 0 revived for connectivity.
    pub revived: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::CameraModelId;
    use nalgebra::UnitQuaternion;

    fn view(id: ImageId, pose: Rigid3) -> StarView {
        StarView { image_id: id, cam_from_star: pose, overlap: 1.0, intrinsics: None, triangulation_angle_deg: None }
    }

    #[test]
    fn rebases_on_the_centre_and_computes_angles() {
        let centre = Rigid3::new(UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3), Vector3::new(1.0, 2.0, 3.0));
        let rel = Rigid3::new(UnitQuaternion::identity(), Vector3::new(-1.0, 0.0, 0.0)); // member centre at +x
        let star = LocalStar {
            views: vec![view(1, centre), view(2, rel * centre)],
            // One point 1 unit in front of the centre camera, expressed in the star frame.
            points: vec![centre.inverse().transform_point(&Vector3::new(0.0, 0.0, 1.0))],
        };
        let m = star.member_from_center(1);
        assert!((m.translation - rel.translation).norm() < 1e-12 && m.rotation.angle_to(&rel.rotation) < 1e-12);
        assert!((star.position_in_center_frame(1) - Vector3::x()).norm() < 1e-12);
        assert!((star.triangulation_angle_deg(1).unwrap() - 45.0).abs() < 1e-9);
        assert_eq!(star.center_id(), Some(1));
    }

    #[test]
    fn low_overlap_edges_are_filtered_unless_the_graph_needs_them() {
        let mut set = StarSet::default();
        set.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 100.0, 64, 48));
        for id in 1..=5 {
            set.images.insert(id, StarImage { image_id: id, name: format!("{id}.jpg"), camera_id: 1 });
        }
        let star = |ids: &[(ImageId, f64)]| LocalStar {
            views: ids.iter().map(|&(id, o)| StarView { overlap: o, ..view(id, Rigid3::identity()) }).collect(),
            points: vec![],
        };
        // 1–2 strong, 1–3 weak but 3 also strongly linked to 2, 2–4 weak and 4's only link,
        // 4–5 overlap 0 and 5's only link.
        set.stars.push(star(&[(1, 1.0), (2, 0.6), (3, 0.02)]));
        set.stars.push(star(&[(2, 1.0), (3, 0.5), (4, 0.03)]));
        set.stars.push(star(&[(4, 1.0), (5, 0.0)]));
        let stats = set.filter_low_overlap_edges(0.05);
        assert_eq!(stats, OverlapFilterStats { edges: 5, removed: 1, kept_for_connectivity: 1, revived: 1 });
        assert_eq!(set.stars[0].views[2].overlap, 0.0, "1–3 is redundant: removed");
        assert_eq!(set.stars[1].views[2].overlap, 0.03, "2–4 is 4's only link: kept");
        assert_eq!(set.stars[2].views[1].overlap, REVIVED_OVERLAP, "4–5 revived");
        assert_eq!(set.stars[0].views[1].overlap, 0.6);
    }

    #[test]
    fn validation_names_the_problem() {
        let mut set = StarSet::default();
        set.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 100.0, 64, 48));
        for id in 1..=2 {
            set.images.insert(id, StarImage { image_id: id, name: format!("{id}.jpg"), camera_id: 1 });
        }
        set.stars
            .push(LocalStar { views: vec![view(1, Rigid3::identity()), view(2, Rigid3::identity())], points: vec![] });
        set.validate().unwrap();
        set.stars[0].views[1].overlap = f64::NAN;
        let e = set.validate().unwrap_err().to_string();
        assert!(e.contains("star 0 view 1"), "{e}");
        set.stars[0].views[1].overlap = 0.5;
        set.stars[0].views[1].image_id = 9;
        assert!(set.validate().unwrap_err().to_string().contains("unknown image id 9"));
    }
}
