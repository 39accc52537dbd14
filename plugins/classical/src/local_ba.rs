//! Local bundle adjustment of a star and the filter after it.
//!
//! The BA problem is a small [`Reconstruction`] with local ids: the centre is image/frame 1
//! (its pose, the identity, is constant), registered members are 2, 3, … in registration
//! order, so the core's `TwoCamsFromWorld` gauge fixes, besides the constant centre, one
//! translation coordinate of the initial member (the star's scale). Points keep the centre
//! keypoint index as id. Loss: Huber of scale `ba_huber_px`; intrinsics constant unless
//! `refine_intrinsics`.
//!
//! At most about `ba_max_points` points enter the problem: every `k`-th point seen by at
//! least two members (track length ≥ 3; `k = ⌈n₃ / ba_max_points⌉`, in centre-keypoint order)
//! plus every point of a member with fewer than `4 · min_inliers` observations in such points.
//! Two-view points (centre + one member) are left out otherwise: a wrong match that happens to
//! lie within the threshold of its epipolar line fits any pose there, and would bias the poses. After each pass the other points are
//! re-triangulated from their active observations with the adjusted poses, and every
//! observation reprojecting above `max_reproj_error_px` is deactivated (a point whose centre
//! observation fails is removed).

use std::collections::BTreeSet;

use gluemap_core::geometry::triangulation::triangulate_multi_view;
use gluemap_core::optim::bundle_adjustment::{bundle_adjust, BundleAdjustmentOptions, Gauge};
use gluemap_core::optim::loss::{BuiltinLoss, LossKind};
use gluemap_core::scene::{Image, Point2D, Point3D, Reconstruction, Rigid3, TrackElement};
use nalgebra::{Matrix3x4, Vector2};

use crate::incremental::Incremental;

/// Local image id of the centre in the BA problem.
const CENTRE_LOCAL_ID: u32 = 1;

/// What the local BA did (summed over passes).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LocalBaReport {
    /// The last pass's termination and message (`BaSummary::line`).
    pub last_summary: String,
    pub passes: usize,
    pub iterations: usize,
    pub num_points: usize,
    pub num_observations: usize,
    pub initial_rms_px: f64,
    pub final_rms_px: f64,
    /// Observations deactivated by the filters after the passes.
    pub num_filtered_observations: usize,
}

/// Runs the BA passes (if enabled) and the filter; returns the report.
pub(crate) fn adjust_and_filter(inc: &mut Incremental<'_, '_>) -> Result<LocalBaReport, String> {
    let mut report = LocalBaReport::default();
    if !inc.options.local_ba {
        report.num_filtered_observations = filter(inc, &vec![false; inc.tracks.num_centre_keypoints()]).0;
        return Ok(report);
    }
    for pass in 0..inc.options.ba_passes {
        let selected = select_points(inc);
        let (mut rec, num_obs) = build_problem(inc, &selected);
        if num_obs == 0 {
            break;
        }
        let ba_options = BundleAdjustmentOptions {
            refine_focal_length: inc.options.refine_intrinsics,
            refine_principal_point: false,
            refine_extra_params: inc.options.refine_intrinsics,
            loss: BuiltinLoss { kind: LossKind::Huber, scale: inc.options.ba_huber_px },
            constant_frames: BTreeSet::from([CENTRE_LOCAL_ID]),
            gauge: Gauge::TwoCamsFromWorld,
            num_threads: inc.options.deterministic_ba.then_some(1),
            ..BundleAdjustmentOptions::default()
        };
        let mut ba_options = ba_options;
        ba_options.solver.max_num_iterations = inc.options.ba_iterations;
        let summary = bundle_adjust(&mut rec, &ba_options).map_err(|e| e.to_string())?;
        if pass == 0 {
            report.initial_rms_px = summary.initial_rms_px;
        }
        report.final_rms_px = summary.final_rms_px;
        report.last_summary = format!("{} {}", summary.line(), summary.message);
        report.passes += 1;
        report.iterations += summary.iterations;
        report.num_points = summary.num_points;
        report.num_observations = summary.num_observations;
        read_back(inc, &rec, &selected);
        let (removed, removed_in_ba) = filter(inc, &selected);
        report.num_filtered_observations += removed;
        if removed_in_ba == 0 {
            break;
        }
    }
    Ok(report)
}

/// Which centre keypoints' points enter the BA (see the module docs).
fn select_points(inc: &Incremental<'_, '_>) -> Vec<bool> {
    let t = &inc.tracks;
    let n = t.num_centre_keypoints();
    let active_members = |i: usize| t.entries[t.entries_of(i)].iter().filter(|e| e.active).count();
    // Observations per member in multi-member points (track length ≥ 3).
    let mut multi_obs = vec![0usize; inc.members.len()];
    let mut num_multi = 0usize;
    for i in 0..n {
        if t.xyz[i].is_none() || active_members(i) < 2 {
            continue;
        }
        num_multi += 1;
        for e in t.entries[t.entries_of(i)].iter().filter(|e| e.active) {
            multi_obs[e.member as usize] += 1;
        }
    }
    let sparse_limit = 4 * inc.options.min_inliers;
    let stride = num_multi.div_ceil(inc.options.ba_max_points).max(1);
    let mut selected = vec![false; n];
    let mut rank = 0usize;
    for i in 0..n {
        if t.xyz[i].is_none() {
            continue;
        }
        let num_active = active_members(i);
        if num_active == 0 {
            continue;
        }
        let entries = &t.entries[t.entries_of(i)];
        let sparse = entries.iter().any(|e| e.active && multi_obs[e.member as usize] < sparse_limit);
        if num_active >= 2 {
            selected[i] = rank % stride == 0 || sparse;
            rank += 1;
        } else {
            selected[i] = sparse;
        }
    }
    selected
}

/// Local image id of member `mi` (registration rank + 2), None if not registered.
fn local_ids(inc: &Incremental<'_, '_>) -> Vec<Option<u32>> {
    let mut ids = vec![None; inc.members.len()];
    for (rank, (mi, _)) in inc.registered.iter().enumerate() {
        if inc.members[*mi].pose.is_some() {
            ids[*mi] = Some(rank as u32 + 2);
        }
    }
    ids
}

/// The BA problem of the selected points; returns it with its number of observations.
fn build_problem(inc: &Incremental<'_, '_>, selected: &[bool]) -> (Reconstruction, usize) {
    let ids = local_ids(inc);
    let t = &inc.tracks;
    let mut points2d: Vec<Vec<Point2D>> = vec![Vec::new(); inc.members.len()];
    let mut centre_points2d: Vec<Point2D> = Vec::new();
    let mut rec = Reconstruction::new();
    let mut num_obs = 0usize;
    for (i, _) in selected.iter().enumerate().filter(|(_, s)| **s) {
        let Some(xyz) = t.xyz[i] else { continue };
        let id = i as u64;
        let mut track = Vec::new();
        track.push(TrackElement { image_id: CENTRE_LOCAL_ID, point2d_idx: centre_points2d.len() as u32 });
        centre_points2d.push(Point2D { xy: inc.centre.keypoints[i], point3d_id: Some(id) });
        for e in &t.entries[t.entries_of(i)] {
            let (true, Some(local)) = (e.active, ids[e.member as usize]) else { continue };
            let m = &inc.members[e.member as usize];
            let list = &mut points2d[e.member as usize];
            track.push(TrackElement { image_id: local, point2d_idx: list.len() as u32 });
            list.push(Point2D { xy: m.keypoints[e.keypoint as usize], point3d_id: Some(id) });
        }
        num_obs += track.len();
        rec.points3d.insert(id, Point3D { xyz, color: [0; 3], error: 0.0, track });
    }
    rec.cameras.insert(inc.centre.camera.camera_id, inc.centre.camera.clone());
    rec.add_image_with_trivial_frame(
        Image {
            image_id: CENTRE_LOCAL_ID,
            name: String::new(),
            camera_id: inc.centre.camera.camera_id,
            frame_id: CENTRE_LOCAL_ID,
            points2d: centre_points2d,
        },
        Some(Rigid3::identity()),
    );
    for (mi, list) in points2d.into_iter().enumerate() {
        let (Some(local), Some(pose)) = (ids[mi], inc.members[mi].pose) else { continue };
        let m = &inc.members[mi];
        rec.cameras.entry(m.camera.camera_id).or_insert_with(|| m.camera.clone());
        rec.add_image_with_trivial_frame(
            Image {
                image_id: local,
                name: String::new(),
                camera_id: m.camera.camera_id,
                frame_id: local,
                points2d: list,
            },
            Some(pose),
        );
    }
    (rec, num_obs)
}

/// Copies the adjusted poses, points and (if refined) cameras back into the star.
fn read_back(inc: &mut Incremental<'_, '_>, rec: &Reconstruction, selected: &[bool]) {
    let ids = local_ids(inc);
    for (mi, id) in ids.iter().enumerate() {
        let Some(local) = id else { continue };
        if let Some(pose) = rec.cam_from_world(*local).filter(|p| p.is_finite()) {
            inc.members[mi].pose = Some(pose);
        }
        if let Some(cam) = rec.cameras.get(&inc.members[mi].camera.camera_id) {
            inc.members[mi].camera = cam.clone();
        }
    }
    // The centre's frame is constant, its camera is refined with the others.
    if let Some(cam) = rec.cameras.get(&inc.centre.camera.camera_id) {
        if *cam != inc.centre.camera {
            inc.centre_camera_refined = Some(cam.clone());
        }
    }
    for (i, _) in selected.iter().enumerate().filter(|(_, s)| **s) {
        if let Some(p) = rec.points3d.get(&(i as u64)) {
            if p.xyz.iter().all(|c| c.is_finite()) {
                inc.tracks.xyz[i] = Some(p.xyz);
            }
        }
    }
}

/// Re-triangulates the points outside the BA (`!in_ba[i]`) from their active observations and
/// deactivates every observation above `max_reproj_error_px`; returns (observations removed,
/// of which in BA points).
fn filter(inc: &mut Incremental<'_, '_>, in_ba: &[bool]) -> (usize, usize) {
    let centre_camera = inc.centre_camera_refined.clone().unwrap_or_else(|| inc.centre.camera.clone());
    let Incremental { options, centre, members, tracks, .. } = inc;
    let max_sq = options.max_reproj_error_px * options.max_reproj_error_px;
    let identity = Rigid3::identity();
    let mut mats: Vec<Matrix3x4<f64>> = Vec::with_capacity(8);
    let mut rays: Vec<Vector2<f64>> = Vec::with_capacity(8);
    let (mut removed, mut removed_in_ba) = (0usize, 0usize);
    for i in 0..tracks.num_centre_keypoints() {
        let Some(mut x) = tracks.xyz[i] else { continue };
        let range = tracks.entries_of(i);
        if !in_ba[i] {
            mats.clear();
            rays.clear();
            mats.push(identity.matrix3x4());
            rays.push(centre.normalized[i]);
            for e in &tracks.entries[range.clone()] {
                let m = &members[e.member as usize];
                let (true, Some(p)) = (e.active, m.pose.as_ref()) else { continue };
                let Ok(ray) = m.camera.cam_from_img(&m.keypoints[e.keypoint as usize]) else { continue };
                mats.push(p.matrix3x4());
                rays.push(ray);
            }
            if mats.len() >= 2 {
                if let Some(y) = triangulate_multi_view(&mats, &rays) {
                    x = y;
                    tracks.xyz[i] = Some(y);
                }
            }
        }
        let centre_ok = centre_camera
            .img_from_world(&identity, &x)
            .is_some_and(|q| (q - centre.keypoints[i]).norm_squared() <= max_sq);
        let mut num_active = 0usize;
        let mut removed_here = 0usize;
        for e in &mut tracks.entries[range] {
            if !e.active {
                continue;
            }
            let m = &members[e.member as usize];
            let ok = centre_ok
                && m.pose.as_ref().is_some_and(|p| {
                    m.camera
                        .img_from_world(p, &x)
                        .is_some_and(|q| (q - m.keypoints[e.keypoint as usize]).norm_squared() <= max_sq)
                });
            if ok {
                num_active += 1;
            } else {
                e.active = false;
                removed_here += 1;
            }
        }
        if num_active == 0 {
            tracks.xyz[i] = None;
        }
        removed += removed_here;
        if in_ba[i] {
            removed_in_ba += removed_here;
        }
    }
    (removed, removed_in_ba)
}
