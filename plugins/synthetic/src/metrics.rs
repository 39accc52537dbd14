//! How good a star output is: relative-pose errors against ground truth, and their AUC.
//!
//! The paper's metric (§4.1): per image pair the error is `max(rotation error, translation
//! direction error)` (degrees) of the relative pose, and AUC@X integrates the recall curve up to
//! X° ([`gluemap_core::eval::auc::auc_exact`]). The paper scores *whole reconstructions* (all pairs
//! of a dataset's images, one feedforward pass over all of them); a star is the closest analogue
//! here: a feedforward pass over 1 + up to 25 images. Two pair sets are reported:
//!
//! * **all pairs** of a star's members (what a feedforward pass over those images is scored on);
//! * **star edges** (centre → member), what motion averaging consumes.
//!
//! Pair errors use the colmap protocol's definitions ([`colmap_pair_error`]): geodesic rotation
//! angle, and the angle between the translation directions (not sign-invariant).

use gluemap_core::eval::auc::auc_exact;
use gluemap_core::eval::pose_error::colmap_pair_error;
use gluemap_core::pipeline::stages::StarReconstruction;
use gluemap_core::scene::Reconstruction;

/// Errors (degrees) of one star's pairs.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StarPoseErrors {
    /// `max(R, t)` per centre → member edge.
    pub star_edges: Vec<f64>,
    /// Rotation error per centre → member edge.
    pub edge_rotation_deg: Vec<f64>,
    /// `max(R, t)` per pair of members (centre included).
    pub all_pairs: Vec<f64>,
}

impl StarPoseErrors {
    pub fn extend(&mut self, other: StarPoseErrors) {
        self.star_edges.extend(other.star_edges);
        self.edge_rotation_deg.extend(other.edge_rotation_deg);
        self.all_pairs.extend(other.all_pairs);
    }
}

/// The pose errors of one star output against the GT model. Members without a GT pose are
/// skipped.
pub fn star_pose_errors(gt: &Reconstruction, rec: &StarReconstruction) -> StarPoseErrors {
    let poses: Vec<_> =
        rec.members.iter().filter_map(|m| gt.cam_from_world(m.image_id).map(|g| (g, m.cam_from_star))).collect();
    let mut out = StarPoseErrors::default();
    for a in 0..poses.len() {
        for b in a + 1..poses.len() {
            let e = colmap_pair_error(&poses[a].0, &poses[b].0, &poses[a].1, &poses[b].1);
            out.all_pairs.push(e.max());
            if a == 0 {
                out.star_edges.push(e.max());
                out.edge_rotation_deg.push(e.rotation_deg);
            }
        }
    }
    out
}

/// AUC@1, @3, @5 (percent) of a list of errors.
pub fn auc_1_3_5(errors: &[f64]) -> [f64; 3] {
    [auc_exact(errors, 1.0), auc_exact(errors, 3.0), auc_exact(errors, 5.0)]
}
