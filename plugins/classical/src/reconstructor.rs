//! [`ClassicalReconstructor`]: the `LocalReconstructor` slot's classical default, and the
//! outputs it derives per member.
//!
//! Outputs per reconstructed member `j` of a star with centre `i` (after the BA and filter):
//! * `cam_from_star`: the member's pose in the centre camera's frame, in the star's scale
//!   (the initial member's verified relative pose has unit baseline before the BA).
//! * `focal_length`: the camera's mean focal length (`Camera::mean_focal_length`, refined only
//!   if `refine_intrinsics`).
//! * `overlap`: `o_ij = |P_i ∩ P_j| / |P_i|`, with `P_i` the star's points (each observed by the
//!   centre, with at least one active member observation) and `P_i ∩ P_j` those with an active
//!   observation in `j`: the fraction of the centre's reconstructed keypoints that the member
//!   sees, in [0, 1] (the centre itself: 1).
//! * `triangulation_angle_deg`: the median over `P_i ∩ P_j` of the angle at the point between
//!   the rays to the centre (origin) and to the member's centre `c_j = −R_jᵀ t_j`.
//!
//! Members that do not register, or keep fewer than `min_inliers` observations after the
//! filter, are omitted.

use std::sync::Arc;
use std::time::Instant;

use gluemap_core::geometry::triangulation::triangulation_angle;
use gluemap_core::pipeline::stages::{LocalReconstructor, StageError, Star, StarMember, StarReconstruction};
use gluemap_core::scene::{CorrespondenceGraph, Rigid3};
use nalgebra::Vector3;

use crate::error::StarError;
use crate::incremental::{median, Incremental, RegistrationMethod};
use crate::local_ba::{adjust_and_filter, LocalBaReport};
use crate::options::ClassicalOptions;
use crate::tracks::build_star;

/// Counts and timings of one star (for logs and the timing example).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StarStats {
    /// Members other than the centre (after removing duplicates).
    pub num_candidates: usize,
    /// Members in the output, centre excluded.
    pub num_reconstructed: usize,
    pub num_registered_pnp: usize,
    pub num_registered_relative_pose: usize,
    /// Star points and their member observations after the filter.
    pub num_points: usize,
    pub num_observations: usize,
    pub ba: LocalBaReport,
    /// Seconds: building the tracks, initial pair + registration + triangulation, local BA +
    /// filter, outputs.
    pub time_setup_s: f64,
    pub time_incremental_s: f64,
    pub time_ba_s: f64,
    pub time_output_s: f64,
}

/// The classical local reconstructor (see the crate docs).
#[derive(Debug, Clone)]
pub struct ClassicalReconstructor {
    graph: Arc<CorrespondenceGraph>,
    options: ClassicalOptions,
}

impl ClassicalReconstructor {
    pub fn new(graph: Arc<CorrespondenceGraph>, options: ClassicalOptions) -> Self {
        Self { graph, options }
    }

    pub fn options(&self) -> &ClassicalOptions {
        &self.options
    }

    /// Reconstructs a star and reports what it did.
    pub fn reconstruct_with_stats(&self, star: &Star) -> Result<(StarReconstruction, StarStats), StarError> {
        let t0 = Instant::now();
        let (centre, members, tracks) = build_star(&self.graph, &star.members)?;
        let mut stats = StarStats { num_candidates: members.len(), ..StarStats::default() };
        let t1 = Instant::now();
        let mut inc = Incremental::new(&self.options, &centre, members, tracks);
        let initialized = inc.run();
        let t2 = Instant::now();
        if initialized {
            stats.ba = adjust_and_filter(&mut inc)
                .map_err(|message| StarError::BundleAdjustment { centre: centre.image_id, message })?;
        }
        let t3 = Instant::now();

        let centre_camera = inc.centre_camera_refined.as_ref().unwrap_or(&centre.camera);
        let mut out = Vec::with_capacity(inc.members.len() + 1);
        out.push(StarMember {
            image_id: centre.image_id,
            camera_id: centre_camera.camera_id,
            cam_from_star: Rigid3::identity(),
            focal_length: centre_camera.mean_focal_length(),
            overlap: 1.0,
            triangulation_angle_deg: None,
            depth: None,
        });
        if initialized {
            let t = &inc.tracks;
            let num_points = t.num_points();
            stats.num_points = num_points;
            let mut shared = vec![0usize; inc.members.len()];
            let mut angles: Vec<Vec<f64>> = vec![Vec::new(); inc.members.len()];
            let centres: Vec<Option<Vector3<f64>>> = inc.members.iter().map(|m| m.pose.map(|p| p.center())).collect();
            for i in 0..t.num_centre_keypoints() {
                let Some(x) = t.xyz[i] else { continue };
                for e in &t.entries[t.entries_of(i)] {
                    let Some(c) = centres[e.member as usize].filter(|_| e.active) else { continue };
                    shared[e.member as usize] += 1;
                    angles[e.member as usize].push(triangulation_angle(&Vector3::zeros(), &c, &x).to_degrees());
                }
            }
            stats.num_observations = shared.iter().sum();
            for (mi, m) in inc.members.iter().enumerate() {
                let Some(pose) = m.pose else { continue };
                if shared[mi] < self.options.min_inliers {
                    continue;
                }
                let overlap =
                    if num_points > 0 { (shared[mi] as f64 / num_points as f64).clamp(0.0, 1.0) } else { 0.0 };
                out.push(StarMember {
                    image_id: m.image_id,
                    camera_id: m.camera.camera_id,
                    cam_from_star: pose,
                    focal_length: m.camera.mean_focal_length(),
                    overlap,
                    triangulation_angle_deg: median(&mut angles[mi]),
                    depth: None,
                });
            }
            for (_, method) in &inc.registered {
                match method {
                    RegistrationMethod::Pnp => stats.num_registered_pnp += 1,
                    RegistrationMethod::RelativePose => stats.num_registered_relative_pose += 1,
                    RegistrationMethod::InitialPair => {}
                }
            }
        }
        stats.num_reconstructed = out.len() - 1;
        let t4 = Instant::now();
        stats.time_setup_s = (t1 - t0).as_secs_f64();
        stats.time_incremental_s = (t2 - t1).as_secs_f64();
        stats.time_ba_s = (t3 - t2).as_secs_f64();
        stats.time_output_s = (t4 - t3).as_secs_f64();
        tracing::debug!(
            centre = centre.image_id,
            candidates = stats.num_candidates,
            reconstructed = stats.num_reconstructed,
            points = stats.num_points,
            ba_rms_px = stats.ba.final_rms_px,
            "classical star"
        );
        Ok((StarReconstruction { star: star.clone(), members: out }, stats))
    }
}

impl LocalReconstructor for ClassicalReconstructor {
    fn name(&self) -> &str {
        "classical"
    }

    fn reconstruct(&self, star: &Star) -> Result<StarReconstruction, StageError> {
        self.reconstruct_with_stats(star).map(|(r, _)| r).map_err(StageError::from)
    }

    /// Stars from the verified pairs' relative poses, triangulated at the graph's cameras.
    fn uses_graph_intrinsics(&self) -> bool {
        true
    }
}
