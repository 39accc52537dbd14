//! Incremental reconstruction of a star from its verified two-view geometries: initial pair,
//! registration of the other members by P3P LO-RANSAC, multi-view triangulation.
//!
//! * **Initial member**: among members with a verified relative pose and at least
//!   `min_inliers` matches, the one maximizing `n · min(1, θ̃ / init_good_angle_deg)`, with `n`
//!   the inlier count and `θ̃` the median triangulation angle of (at most 256, evenly strided)
//!   matches triangulated with the unit-baseline relative pose (midpoint method). Members with
//!   `θ̃ < min_tri_angle_deg` are not eligible. Its pose is the verified `cam_member_from_centre`
//!   (unit baseline: this fixes the star's scale).
//! * **Registration**: repeatedly the unregistered member with the most 2D–3D correspondences
//!   (member keypoint ↔ centre keypoint ↔ star point), by P3P LO-RANSAC + refinement; if that
//!   fails and `relative_pose_fallback`, from its verified relative pose with the translation
//!   scaled by the median depth ratio `z_star / z_unit` of the shared points (depths in the
//!   centre camera; `z_unit` from the unit-baseline two-view triangulation), accepted when at
//!   least `min_inliers` shared points then reproject within `max_reproj_error_px`.
//! * **Triangulation** after each registration: a centre keypoint seen by the new member and
//!   without a point is triangulated from the centre and every registered member observing it
//!   (`triangulate_multi_view` + `check_point`; on failure from the centre and the new member
//!   alone); existing points gain the new member's observation if it reprojects within
//!   `max_reproj_error_px`.

use gluemap_core::geometry::absolute_pose::{estimate_absolute_pose, AbsolutePoseOptions};
use gluemap_core::geometry::ransac::RansacOptions;
use gluemap_core::geometry::triangulation::{
    check_point, triangulate_midpoint, triangulate_multi_view, triangulation_angle, Observation, TriangulationChecks,
};
use gluemap_core::scene::Rigid3;
use nalgebra::{Matrix3x4, Vector2, Vector3};

use crate::options::ClassicalOptions;
use crate::tracks::{Centre, Member, StarTracks};

/// Matches sampled per member to estimate its median triangulation angle.
const INIT_ANGLE_SAMPLES: usize = 256;

/// The median of `v` (upper median for even lengths), reordering `v`; None if empty.
pub(crate) fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let k = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(k, f64::total_cmp);
    Some(*m)
}

/// SplitMix64 of `x`: a seed per (star, member) from the options' seed.
pub(crate) fn mix_seed(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn finite2(v: &Vector2<f64>) -> bool {
    v[0].is_finite() && v[1].is_finite()
}

/// How a member was registered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RegistrationMethod {
    /// The initial member: verified relative pose with unit baseline.
    InitialPair,
    /// P3P LO-RANSAC + refinement on the star's points.
    Pnp,
    /// Verified relative pose, translation scaled by the median depth ratio.
    RelativePose,
}

/// The incremental state of one star.
pub(crate) struct Incremental<'a, 'g> {
    pub options: &'a ClassicalOptions,
    pub centre: &'a Centre<'g>,
    pub members: Vec<Member<'g>>,
    pub tracks: StarTracks,
    /// Per member: how many of its matches see a triangulated point.
    pub num_correspondences: Vec<usize>,
    /// Registration order (member indices) and how each was registered.
    pub registered: Vec<(usize, RegistrationMethod)>,
    /// Members whose registration was tried and failed.
    pub failed: Vec<bool>,
    /// The centre's camera after a BA that refined intrinsics.
    pub centre_camera_refined: Option<gluemap_core::scene::Camera>,
    checks: TriangulationChecks,
    identity: Rigid3,
    // Scratch buffers (reused across members and points).
    points2d: Vec<Vector2<f64>>,
    points3d: Vec<Vector3<f64>>,
    angles: Vec<f64>,
    mats: Vec<Matrix3x4<f64>>,
    rays: Vec<Vector2<f64>>,
}

impl<'a, 'g> Incremental<'a, 'g> {
    pub fn new(
        options: &'a ClassicalOptions,
        centre: &'a Centre<'g>,
        members: Vec<Member<'g>>,
        tracks: StarTracks,
    ) -> Self {
        let n = members.len();
        Self {
            options,
            centre,
            members,
            tracks,
            num_correspondences: vec![0; n],
            registered: Vec::with_capacity(n),
            failed: vec![false; n],
            centre_camera_refined: None,
            checks: TriangulationChecks {
                max_reproj_error_px: options.max_reproj_error_px,
                min_tri_angle_deg: options.min_tri_angle_deg,
            },
            identity: Rigid3::identity(),
            points2d: Vec::new(),
            points3d: Vec::new(),
            angles: Vec::new(),
            mats: Vec::new(),
            rays: Vec::new(),
        }
    }

    /// Runs initialization and registration; returns false when no initial member exists.
    pub fn run(&mut self) -> bool {
        let Some(first) = self.choose_initial_member() else { return false };
        let Some(pose) = self.members[first].relative_pose else { return false };
        self.members[first].pose = Some(pose);
        self.registered.push((first, RegistrationMethod::InitialPair));
        self.extend_tracks(first);
        while let Some(next) = self.next_candidate() {
            match self.register(next) {
                Some(method) => {
                    self.registered.push((next, method));
                    self.extend_tracks(next);
                }
                None => self.failed[next] = true,
            }
        }
        true
    }

    /// The initial member (see the module docs), None if no member is eligible.
    fn choose_initial_member(&mut self) -> Option<usize> {
        let mut best: Option<(f64, usize)> = None;
        for (mi, m) in self.members.iter().enumerate() {
            let Some(pose) = m.relative_pose else { continue };
            if m.matches.len() < self.options.min_inliers {
                continue;
            }
            let r = pose.rotation_matrix();
            let t = pose.translation;
            let c_member = pose.center();
            let stride = m.matches.len().div_ceil(INIT_ANGLE_SAMPLES).max(1);
            self.angles.clear();
            for k in (0..m.matches.len()).step_by(stride) {
                let xc = &self.centre.normalized[m.matches[k][0] as usize];
                let xm = &m.normalized[k];
                if !finite2(xc) || !finite2(xm) {
                    continue;
                }
                let Some(x) = triangulate_midpoint(&r, &t, xc, xm) else { continue };
                if x[2] <= 0.0 || (r * x + t)[2] <= 0.0 {
                    continue;
                }
                self.angles.push(triangulation_angle(&Vector3::zeros(), &c_member, &x).to_degrees());
            }
            if self.angles.len() < self.options.min_inliers.min(m.matches.len().div_ceil(stride)) / 2 {
                continue;
            }
            let Some(angle) = median(&mut self.angles) else { continue };
            if angle < self.options.min_tri_angle_deg {
                continue;
            }
            let score = m.matches.len() as f64 * (angle / self.options.init_good_angle_deg).min(1.0);
            if best.is_none_or(|(s, _)| score > s) {
                best = Some((score, mi));
            }
        }
        best.map(|(_, mi)| mi)
    }

    /// The unregistered, untried member with the most 2D–3D correspondences (lowest index on
    /// ties), if it has at least `min_inliers` of them.
    fn next_candidate(&self) -> Option<usize> {
        let mut best: Option<(usize, usize)> = None;
        for (mi, m) in self.members.iter().enumerate() {
            if m.pose.is_some() || self.failed[mi] {
                continue;
            }
            let n = self.num_correspondences[mi];
            if n >= self.options.min_inliers && best.is_none_or(|(bn, _)| n > bn) {
                best = Some((n, mi));
            }
        }
        best.map(|(_, mi)| mi)
    }

    /// Registers member `mi` (PnP, else the relative-pose fallback); sets its pose.
    fn register(&mut self, mi: usize) -> Option<RegistrationMethod> {
        self.points2d.clear();
        self.points3d.clear();
        let m = &self.members[mi];
        for mt in &m.matches {
            if let Some(x) = self.tracks.xyz[mt[0] as usize] {
                self.points2d.push(m.keypoints[mt[1] as usize]);
                self.points3d.push(x);
            }
        }
        let seed = mix_seed(self.options.seed ^ mix_seed(((self.centre.image_id as u64) << 32) | m.image_id as u64));
        let pnp = AbsolutePoseOptions {
            ransac: RansacOptions {
                max_error: self.options.pnp_max_error_px,
                min_inlier_ratio: self.options.pnp_min_inlier_ratio,
                random_seed: seed,
                ..AbsolutePoseOptions::default().ransac
            },
            min_num_inliers: self.options.min_inliers,
            ..AbsolutePoseOptions::default()
        };
        match estimate_absolute_pose(&m.camera, &self.points2d, &self.points3d, &pnp) {
            Ok(p) if p.num_inliers >= self.options.min_inliers && p.cam_from_world.is_finite() => {
                self.members[mi].pose = Some(p.cam_from_world);
                return Some(RegistrationMethod::Pnp);
            }
            Ok(_) => {}
            Err(e) => tracing::debug!(centre = self.centre.image_id, member = m.image_id, "PnP failed: {e}"),
        }
        if self.options.relative_pose_fallback {
            if let Some(pose) = self.scaled_relative_pose(mi) {
                self.members[mi].pose = Some(pose);
                return Some(RegistrationMethod::RelativePose);
            }
        }
        None
    }

    /// The verified relative pose of member `mi` scaled to the star (see the module docs).
    fn scaled_relative_pose(&mut self, mi: usize) -> Option<Rigid3> {
        let m = &self.members[mi];
        let rel = m.relative_pose?;
        let r = rel.rotation_matrix();
        let c_member = rel.center();
        self.angles.clear();
        for (k, mt) in m.matches.iter().enumerate() {
            let Some(xs) = self.tracks.xyz[mt[0] as usize] else { continue };
            let (xc, xm) = (&self.centre.normalized[mt[0] as usize], &m.normalized[k]);
            if !finite2(xc) || !finite2(xm) {
                continue;
            }
            let Some(xu) = triangulate_midpoint(&r, &rel.translation, xc, xm) else { continue };
            if xu[2] <= 0.0 || xs[2] <= 0.0 {
                continue;
            }
            if triangulation_angle(&Vector3::zeros(), &c_member, &xu).to_degrees() < self.options.min_tri_angle_deg {
                continue;
            }
            self.angles.push(xs[2] / xu[2]);
        }
        if self.angles.len() < self.options.min_inliers {
            return None;
        }
        let scale = median(&mut self.angles)?;
        let pose = Rigid3::new(rel.rotation, rel.translation * scale);
        let max_sq = self.options.max_reproj_error_px * self.options.max_reproj_error_px;
        let supported = m
            .matches
            .iter()
            .filter_map(|mt| self.tracks.xyz[mt[0] as usize].map(|x| (x, m.keypoints[mt[1] as usize])))
            .filter(|(x, px)| m.camera.img_from_world(&pose, x).is_some_and(|q| (q - px).norm_squared() <= max_sq))
            .count();
        (supported >= self.options.min_inliers && pose.is_finite()).then_some(pose)
    }

    /// After registering member `mi`: activates its observations of existing points and
    /// triangulates the centre keypoints it sees that have no point yet.
    fn extend_tracks(&mut self, mi: usize) {
        let Self { centre, members, tracks, num_correspondences, checks, identity, mats, rays, .. } = self;
        let (checks, identity): (&TriangulationChecks, &Rigid3) = (checks, identity);
        let max_sq = checks.max_reproj_error_px * checks.max_reproj_error_px;
        let m = &members[mi];
        let Some(pose) = m.pose.as_ref() else { return };
        let mut views: Vec<Observation<'_>> = Vec::with_capacity(8);
        let mut view_entries: Vec<usize> = Vec::with_capacity(8);
        for (k, mt) in m.matches.iter().enumerate() {
            let ci = mt[0] as usize;
            let range = tracks.entries_of(ci);
            let Some(own) = range.clone().find(|&e| tracks.entries[e].member as usize == mi) else { continue };
            if let Some(x) = tracks.xyz[ci] {
                let ok = m
                    .camera
                    .img_from_world(pose, &x)
                    .is_some_and(|q| (q - m.keypoints[mt[1] as usize]).norm_squared() <= max_sq);
                tracks.entries[own].active = ok;
                continue;
            }
            if !finite2(&centre.normalized[ci]) || !finite2(&m.normalized[k]) {
                continue;
            }
            // All registered views of this centre keypoint: the centre first, then members.
            views.clear();
            view_entries.clear();
            mats.clear();
            rays.clear();
            views.push(Observation { cam_from_world: identity, camera: &centre.camera, xy: centre.keypoints[ci] });
            mats.push(identity.matrix3x4());
            rays.push(centre.normalized[ci]);
            for e in range.clone() {
                let entry = tracks.entries[e];
                let other = &members[entry.member as usize];
                let Some(p) = other.pose.as_ref() else { continue };
                let Ok(ray) = other.camera.cam_from_img(&other.keypoints[entry.keypoint as usize]) else { continue };
                views.push(Observation {
                    cam_from_world: p,
                    camera: &other.camera,
                    xy: other.keypoints[entry.keypoint as usize],
                });
                view_entries.push(e);
                mats.push(p.matrix3x4());
                rays.push(ray);
            }
            let mut point = triangulate_multi_view(mats, rays).filter(|x| check_point(x, &views, checks).is_ok());
            if point.is_none() && views.len() > 2 {
                // Centre + the new member only.
                let j = view_entries.iter().position(|&e| e == own).map(|j| j + 1);
                if let Some(j) = j {
                    let pair_mats = [mats[0], mats[j]];
                    let pair_rays = [rays[0], rays[j]];
                    let pair_views = [views[0], views[j]];
                    point = triangulate_multi_view(&pair_mats, &pair_rays)
                        .filter(|x| check_point(x, &pair_views, checks).is_ok());
                }
            }
            let Some(x) = point else { continue };
            tracks.xyz[ci] = Some(x);
            for (v, &e) in views[1..].iter().zip(&view_entries) {
                let ok =
                    v.camera.img_from_world(v.cam_from_world, &x).is_some_and(|q| (q - v.xy).norm_squared() <= max_sq);
                tracks.entries[e].active = ok;
            }
            for e in range {
                num_correspondences[tracks.entries[e].member as usize] += 1;
            }
        }
    }
}
