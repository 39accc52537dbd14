//! What the local stage takes from a star's depth maps, before they are dropped: the
//! covisibility weights of its edges (paper §3.2, `gluemap_core::estimators::covisibility`) and
//! its virtual points (paper §3.4, `gluemap_core::estimators::virtual_tracks`, steps 1–2).
//!
//! Depth is large (a 518-px map per member per star) and is not cached; the weights replace the
//! members' `overlap` and the ≈ 100 virtual points per star are cached with the star
//! (`star_io::CachedStar`).

use gluemap_core::estimators::covisibility::{star_covisibility, CovisibilityOptions, DepthView};
use gluemap_core::estimators::virtual_tracks::{
    subsample_virtual_points, virtual_points_from_depth, StarVirtualPoints, VirtualPointOptions,
};
use gluemap_core::pipeline::config::LocalConfig;
use gluemap_core::pipeline::stages::{StarReconstruction, Track2D};
use gluemap_core::scene::{CorrespondenceGraph, ImageId};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A star's local reconstruction with what its depth gave.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalStarResult {
    pub reconstruction: StarReconstruction,
    /// Virtual points in the centre camera frame, star units (empty without depth).
    pub virtual_points: Vec<Vector3<f64>>,
    /// Whether the members' overlaps are the depth covisibility (else the backend's).
    pub depth_covisibility: bool,
    /// Deep tracks of the star from the tracker slot (query in the centre first; empty without
    /// a tracker).
    pub deep_tracks: Vec<Track2D>,
}

impl LocalStarResult {
    /// The star as the virtual-track builder takes it (None without virtual points).
    pub fn virtual_points(&self) -> Option<StarVirtualPoints> {
        let center = self.reconstruction.star.center()?;
        if self.virtual_points.is_empty() || self.reconstruction.members.first()?.image_id != center {
            return None;
        }
        Some(StarVirtualPoints {
            center,
            members: self.reconstruction.members.iter().map(|m| (m.image_id, m.cam_from_star)).collect(),
            points: self.virtual_points.clone(),
        })
    }
}

/// A seed per star: the run's seed mixed with the centre's id (SplitMix64's finaliser).
fn star_seed(seed: u64, center: ImageId) -> u64 {
    let mut z = seed ^ (center as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Covisibility weights and virtual points of `rec` from its members' depth (when the centre is
/// the first member and every member has depth), then the depth maps are dropped.
pub fn process_star_depth(
    mut rec: StarReconstruction,
    graph: &CorrespondenceGraph,
    local: &LocalConfig,
    seed: u64,
) -> LocalStarResult {
    let mut virtual_points = Vec::new();
    let mut overlaps: Option<Vec<f64>> = None;
    {
        let views: Option<Vec<DepthView>> = rec
            .members
            .iter()
            .map(|m| {
                let camera = graph.cameras.get(&graph.images.get(&m.image_id)?.camera_id)?;
                DepthView::from_member(m, camera.width, camera.height)
            })
            .collect();
        let centred = rec.star.center().is_some() && rec.members.first().map(|m| m.image_id) == rec.star.center();
        if let (Some(views), true) = (views, centred) {
            let options = CovisibilityOptions {
                threshold_px: local.covisibility_threshold_px,
                stride: local.covisibility_stride.max(1) as usize,
            };
            let cov = star_covisibility(&views, &options);
            if local.covisibility == "depth" {
                overlaps = Some(cov.overlap.clone());
            }
            if local.virtual_points_per_star > 0 {
                let point_options = VirtualPointOptions {
                    points_per_star: local.virtual_points_per_star as usize,
                    ..VirtualPointOptions::default()
                };
                let mut rng = ChaCha8Rng::seed_from_u64(star_seed(seed, rec.members[0].image_id));
                let points = virtual_points_from_depth(&views[0], &cov.center_covisible, &point_options, &mut rng);
                let center_from_star = rec.members[0].cam_from_star.inverse();
                let members_from_center: Vec<_> =
                    rec.members.iter().skip(1).map(|m| m.cam_from_star * center_from_star).collect();
                virtual_points = subsample_virtual_points(&points, &members_from_center, &point_options, &mut rng);
            }
        }
    }
    let depth_covisibility = overlaps.is_some();
    if let Some(o) = overlaps {
        for (m, &o) in rec.members.iter_mut().zip(&o).skip(1) {
            m.overlap = o;
        }
    }
    for m in rec.members.iter_mut() {
        m.depth = None;
    }
    LocalStarResult { reconstruction: rec, virtual_points, depth_covisibility, deep_tracks: Vec::new() }
}
