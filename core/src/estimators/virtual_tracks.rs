//! Virtual tracks: 3D points from a star's depth, projected into its members, as extra
//! observations of the augmented bundle adjustment (paper §3.4, reference-notes.md §7.5, §12,
//! §17.1, §18).
//!
//! A virtual track carries a star's *local* relative poses into the global bundle adjustment:
//! its observations are where the star's own reconstruction puts one of its points in each
//! member. Where SIFT is weak (few tracks between two views) they hold the views together.
//!
//! # Steps
//!
//! 1. **Points from depth** ([`virtual_points_from_depth`], local stage, §7.5): on a regular grid
//!    of the centre's depth map (step = longer side / 37, the paper's 14 px at 518 px), a
//!    point at the centre's depth where that pixel is covisible with another member
//!    ([`super::covisibility`]) and inside the inter-quartile range of the covisible depths,
//!    else at their median; every depth then gets multiplicative noise `d' = d (1 + σ N(0, 1))`
//!    (σ = 0.1, the reference's value, seeded here). Points are in the centre camera frame,
//!    star units.
//! 2. **Subsampling** ([`subsample_virtual_points`], local stage, §12.2): a point is *valid* in
//!    a member when its ray there is at least `min_angle_deg` (5°) off the image plane,
//!    `|z| ≥ sin 5° ‖p‖` (behind the camera counts); 5 random valid points per member, then
//!    weighted draws without replacement (weight = number of members where the point is valid)
//!    up to `points_per_star` (100).
//! 3. **Tracks** ([`build_virtual_tracks`], bundle-adjustment stage, §12.3, §17.1): with the star
//!    scale `s_l` from similarity averaging a point `p` becomes `p / s_l` (global units) and its
//!    world position is `X = T_c⁻¹ (p / s_l)` (global pose of the centre). Its observation in
//!    member `m` is the projection of `q = T_{mc} (p / s_l)` with the star's own relative pose
//!    `T_{mc}` (translation ÷ `s_l`) — or, for the first `global_fraction` (10 %) of the points,
//!    of `T_m X` with the global poses — through the component's (averaged) intrinsics,
//!    projected through the signed depth. An observation whose ray `q` is more than
//!    `max_angle_error_deg` (0.5°) from the global ray `T_m X` is dropped (the reference's
//!    inlier test: local observations survive where local and global relative poses agree);
//!    a track keeps at least 2 observations.
//! 4. **Mixing** (§18, [`super::track_mixing`]): tracks are visited in a seeded random order; a
//!    track is kept when some pair of its images has at most `min_sift_support` (512) supporting
//!    tracks so far, and then counts for all its pairs. The count starts from the caller's
//!    `pair_support` (the SIFT support, [`PairSupport::from_graph`]).
//!    So virtual tracks go only where SIFT does not already tie two views together.

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0)` also rejects NaN

use std::collections::BTreeMap;

use nalgebra::Vector3;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::covisibility::DepthView;
use super::star_simulation::gaussian;
use super::track_mixing::PairSupport;
use crate::optim::bundle_adjustment::{VirtualObservation, VirtualTrack};
use crate::scene::{ImageId, Reconstruction, Rigid3};

/// Grid points along the longer side of the centre's depth map (paper: 518 / 14 = 37).
pub const GRID_POINTS_LONG_SIDE: usize = 37;

/// Options of [`virtual_points_from_depth`] and [`subsample_virtual_points`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualPointOptions {
    /// Relative depth noise σ (reference: 0.1).
    pub depth_noise_rel: f64,
    /// Points kept per star (reference: 100).
    pub points_per_star: usize,
    /// Random valid points per member before the weighted fill (reference: 5).
    pub min_per_member: usize,
    /// Plane-angle rule: a point is valid in a member when its ray is at least this far from
    /// the image plane (degrees; reference: 5).
    pub min_angle_deg: f64,
}

impl Default for VirtualPointOptions {
    fn default() -> Self {
        Self { depth_noise_rel: 0.1, points_per_star: 100, min_per_member: 5, min_angle_deg: 5.0 }
    }
}

/// The `q`-quantile of sorted values (linear interpolation, NumPy's default).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Step 1 (module docs): grid points of the centre's depth, centre camera frame, star units.
/// `covisible` is the centre's per-pixel mask (`StarCovisibility::center_covisible`). Empty when
/// the centre has no depth at all.
pub fn virtual_points_from_depth(
    center: &DepthView<'_>,
    covisible: &[bool],
    options: &VirtualPointOptions,
    rng: &mut ChaCha8Rng,
) -> Vec<Vector3<f64>> {
    let (w, h) = (center.width(), center.height());
    let depth = |i: usize| center.depth.depth[i] as f64;
    let has = |i: usize| depth(i).is_finite() && depth(i) > 0.0;
    let mut covisible_depths: Vec<f64> =
        (0..w * h).filter(|&i| covisible.get(i).copied().unwrap_or(false) && has(i)).map(depth).collect();
    if covisible_depths.is_empty() {
        // No covisible pixel: the median of all depths stands in (the reference's 1000 units
        // would put every point at infinity).
        covisible_depths = (0..w * h).filter(|&i| has(i)).map(depth).collect();
        if covisible_depths.is_empty() {
            return Vec::new();
        }
    }
    covisible_depths.sort_by(f64::total_cmp);
    let (q25, median, q75) =
        (quantile(&covisible_depths, 0.25), quantile(&covisible_depths, 0.5), quantile(&covisible_depths, 0.75));
    let step = (w.max(h) / GRID_POINTS_LONG_SIDE).max(1);
    let mut out = Vec::new();
    for gy in 0..h / step {
        for gx in 0..w / step {
            let (c, r) = (gx * step + step / 2, gy * step + step / 2);
            let i = r * w + c;
            let kept = covisible.get(i).copied().unwrap_or(false) && has(i) && depth(i) > q25 && depth(i) < q75;
            let d = if kept { depth(i) } else { median };
            let d = d + options.depth_noise_rel * d * gaussian(rng);
            if d > 0.0 {
                out.push(center.unproject(c, r, d));
            }
        }
    }
    out
}

/// The plane-angle rule: `|p_z| ≥ sin(min_angle) ‖p‖`.
fn valid_direction(p: &Vector3<f64>, sin_min_angle: f64) -> bool {
    let n = p.norm();
    n > 0.0 && p.z.abs() >= sin_min_angle * n
}

/// Step 2 (module docs): the points kept, in order (`members_from_center`: `T_{mc}` of every
/// non-centre member, star units).
pub fn subsample_virtual_points(
    points: &[Vector3<f64>],
    members_from_center: &[Rigid3],
    options: &VirtualPointOptions,
    rng: &mut ChaCha8Rng,
) -> Vec<Vector3<f64>> {
    let sin_min = options.min_angle_deg.to_radians().sin();
    let valid: Vec<Vec<bool>> = members_from_center
        .iter()
        .map(|t| points.iter().map(|p| valid_direction(&t.transform_point(p), sin_min)).collect())
        .collect();
    let mut chosen: Vec<usize> = Vec::new();
    let mut taken = vec![false; points.len()];
    for v in &valid {
        let mut candidates: Vec<usize> = (0..points.len()).filter(|&k| v[k]).collect();
        candidates.shuffle(rng);
        for &k in candidates.iter().take(options.min_per_member) {
            if !taken[k] {
                taken[k] = true;
                chosen.push(k);
            }
        }
    }
    // Weighted draws without replacement (weight = members where the point is valid).
    let mut weight: Vec<f64> =
        (0..points.len()).map(|k| if taken[k] { 0.0 } else { valid.iter().filter(|v| v[k]).count() as f64 }).collect();
    while chosen.len() < options.points_per_star {
        let total: f64 = weight.iter().sum();
        if !(total > 0.0) {
            break;
        }
        let mut u = rng.random::<f64>() * total;
        let mut pick = None;
        for (k, &wk) in weight.iter().enumerate() {
            if wk > 0.0 {
                pick = Some(k);
                if u < wk {
                    break;
                }
                u -= wk;
            }
        }
        let Some(k) = pick else { break };
        weight[k] = 0.0;
        chosen.push(k);
    }
    chosen.into_iter().map(|k| points[k]).collect()
}

/// One star's virtual points as the bundle-adjustment stage sees them.
#[derive(Debug, Clone, PartialEq)]
pub struct StarVirtualPoints {
    pub center: ImageId,
    /// `(image, cam_from_star)` of every member, the centre included (star units).
    pub members: Vec<(ImageId, Rigid3)>,
    /// Points in the centre camera frame, star units, in [`subsample_virtual_points`]' order.
    pub points: Vec<Vector3<f64>>,
}

/// Options of [`build_virtual_tracks`].
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualTrackOptions {
    /// Fraction of each star's points observed through the global poses (reference: 0.1).
    pub global_fraction: f64,
    /// Observations whose ray is farther than this from the global ray are dropped (degrees;
    /// reference: 0.5).
    pub max_angle_error_deg: f64,
    /// Plane-angle rule (degrees; reference: 5).
    pub min_angle_deg: f64,
    /// A track is kept while one of its image pairs has at most this many supporting tracks
    /// (reference: 512).
    pub min_sift_support: usize,
    /// At most this many tracks (0: no cap).
    pub max_tracks: usize,
    /// Pair-level mixing: a member's observation is kept only when its pair with the centre has
    /// at most `min_sift_support` SIFT support (the issue's "virtual tracks only for image pairs
    /// with fewer than 512 SIFT matches"); false = the reference's track-level rule alone.
    pub per_pair: bool,
    pub seed: u64,
}

impl Default for VirtualTrackOptions {
    fn default() -> Self {
        Self {
            global_fraction: 0.1,
            max_angle_error_deg: 0.5,
            min_angle_deg: 5.0,
            min_sift_support: 512,
            max_tracks: 0,
            per_pair: false,
            seed: 0,
        }
    }
}

/// Counts of [`build_virtual_tracks`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct VirtualTrackStats {
    /// Stars whose centre and scale are in the model.
    pub stars: usize,
    /// Candidate tracks (points of those stars).
    pub candidates: usize,
    /// Observations dropped by the angular test against the global poses.
    pub angle_rejected: usize,
    /// Observations dropped by the plane-angle rule.
    pub plane_rejected: usize,
    /// Tracks left with fewer than 2 observations.
    pub too_short: usize,
    /// Tracks the mixing left out (every pair already supported).
    pub supported_elsewhere: usize,
    /// Member observations left out by the pair-level mixing.
    pub pair_supported_observations: usize,
    pub tracks: usize,
    pub observations: usize,
}

/// Steps 3 and 4 (module docs). `star_scales[centre] = s_l`; `pair_support` the SIFT support of
/// the pairs ([`PairSupport::from_graph`]). Stars whose centre is not registered in `rec` or has no scale are
/// skipped, as are members not registered in `rec`.
pub fn build_virtual_tracks(
    rec: &Reconstruction,
    stars: &[StarVirtualPoints],
    star_scales: &BTreeMap<ImageId, f64>,
    pair_support: &PairSupport,
    options: &VirtualTrackOptions,
) -> (Vec<VirtualTrack>, VirtualTrackStats) {
    let mut stats = VirtualTrackStats::default();
    let sin_min = options.min_angle_deg.to_radians().sin();
    let cos_max = options.max_angle_error_deg.to_radians().cos();
    let mut candidates: Vec<VirtualTrack> = Vec::new();
    for star in stars {
        let Some(&scale) = star_scales.get(&star.center) else { continue };
        let Some(center_pose) = rec.cam_from_world(star.center) else { continue };
        let Some(&(_, center_from_star)) = star.members.iter().find(|(id, _)| *id == star.center) else { continue };
        if !(scale.is_finite() && scale > 0.0) {
            continue;
        }
        stats.stars += 1;
        let world_from_center = center_pose.inverse();
        // (image, camera, local T_mc in global units, global cam_from_world).
        let members: Vec<(ImageId, &crate::scene::Camera, Rigid3, Rigid3)> = star
            .members
            .iter()
            .filter(|(id, _)| *id != star.center)
            .filter_map(|&(id, cam_from_star)| {
                let pose = rec.cam_from_world(id)?;
                let camera = rec.cameras.get(&rec.images.get(&id)?.camera_id)?;
                let mut local = cam_from_star * center_from_star.inverse();
                local.translation /= scale;
                Some((id, camera, local, pose))
            })
            .collect();
        let Some(center_camera) = rec.images.get(&star.center).and_then(|im| rec.cameras.get(&im.camera_id)) else {
            continue;
        };
        let num_global = (options.global_fraction * star.points.len() as f64) as usize;
        for (k, p) in star.points.iter().enumerate() {
            stats.candidates += 1;
            let p = p / scale;
            let x = world_from_center.transform_point(&p);
            let mut observations = Vec::with_capacity(members.len() + 1);
            if let Some(xy) = center_camera.img_from_cam(&p) {
                observations.push(VirtualObservation { image_id: star.center, xy });
            }
            for (id, camera, local, global) in &members {
                if options.per_pair && pair_support.get(star.center, *id) > options.min_sift_support {
                    stats.pair_supported_observations += 1;
                    continue;
                }
                let q_global = global.transform_point(&x);
                let q = if k < num_global { q_global } else { local.transform_point(&p) };
                if !valid_direction(&q, sin_min) {
                    stats.plane_rejected += 1;
                    continue;
                }
                let cos = q.dot(&q_global) / (q.norm() * q_global.norm());
                if !(cos >= cos_max) {
                    stats.angle_rejected += 1;
                    continue;
                }
                if let Some(xy) = camera.img_from_cam_unchecked(&q) {
                    observations.push(VirtualObservation { image_id: *id, xy });
                }
            }
            if observations.len() < 2 {
                stats.too_short += 1;
                continue;
            }
            candidates.push(VirtualTrack::new(x, observations));
        }
    }
    // Mixing: seeded order, keep a track while one of its pairs is under-supported.
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(options.seed));
    let mut support = pair_support.clone();
    let mut keep = vec![false; candidates.len()];
    let mut kept = 0usize;
    for &t in &order {
        if options.max_tracks > 0 && kept >= options.max_tracks {
            break;
        }
        let images: Vec<ImageId> = candidates[t].observations.iter().map(|o| o.image_id).collect();
        if !support.admit(&images, options.min_sift_support) {
            continue;
        }
        keep[t] = true;
        kept += 1;
    }
    stats.supported_elsewhere = candidates.len() - kept;
    let tracks: Vec<VirtualTrack> = candidates.into_iter().zip(keep).filter(|(_, k)| *k).map(|(t, _)| t).collect();
    stats.tracks = tracks.len();
    stats.observations = tracks.iter().map(|t| t.observations.len()).sum();
    (tracks, stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimators::covisibility::{star_covisibility, CovisibilityOptions};
    use crate::pipeline::stages::DepthMap;
    use crate::scene::{Camera, CameraModelId, Image};
    use nalgebra::UnitQuaternion;

    fn pose(yaw_deg: f64, center: Vector3<f64>) -> Rigid3 {
        let r = UnitQuaternion::from_euler_angles(0.0, yaw_deg.to_radians(), 0.0);
        Rigid3::new(r, -(r * center))
    }

    /// Three cameras on a line looking at +z, a model with their exact global poses (world =
    /// star frame × 1/scale).
    fn model(scale: f64) -> (Reconstruction, Vec<(ImageId, Rigid3)>) {
        let mut rec = Reconstruction::new();
        rec.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 100.0, 100, 80));
        let mut members = Vec::new();
        for (k, (yaw, x)) in [(0.0, 0.0), (-3.0, 1.0), (3.0, -1.0)].iter().enumerate() {
            let id = k as u32 + 1;
            let global = pose(*yaw, Vector3::new(*x, 0.0, 0.0));
            let image = Image { image_id: id, name: format!("{id}.png"), camera_id: 1, frame_id: 0, points2d: vec![] };
            rec.add_image_with_trivial_frame(image, Some(global));
            let mut star = global;
            star.translation *= scale;
            members.push((id, star));
        }
        (rec, members)
    }

    fn plane(w: u32, h: u32, depth: f32) -> DepthMap {
        DepthMap { width: w, height: h, depth: vec![depth; (w * h) as usize], confidence: vec![1.0; (w * h) as usize] }
    }

    #[test]
    fn points_from_depth_lie_on_the_grid_at_the_centre_depth() {
        let map = plane(74, 37, 10.0);
        let view = DepthView { cam_from_star: Rigid3::identity(), fx: 74.0, fy: 74.0, cx: 37.0, cy: 18.5, depth: &map };
        let covisible = vec![true; 74 * 37];
        let options = VirtualPointOptions { depth_noise_rel: 0.0, ..VirtualPointOptions::default() };
        let pts = virtual_points_from_depth(&view, &covisible, &options, &mut ChaCha8Rng::seed_from_u64(1));
        // Step 2 px → 37 × 18 points, every one at depth 10 (a constant map: all at the median).
        assert_eq!(pts.len(), 37 * 18);
        assert!(pts.iter().all(|p| (p.z - 10.0).abs() < 1e-9));
        // With noise the depths spread by ≈ 10 %.
        let noisy = virtual_points_from_depth(
            &view,
            &covisible,
            &VirtualPointOptions::default(),
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        let sd = (noisy.iter().map(|p| (p.z - 10.0).powi(2)).sum::<f64>() / noisy.len() as f64).sqrt();
        assert!((sd - 1.0).abs() < 0.15, "sd {sd}");
    }

    #[test]
    fn subsampling_takes_points_valid_in_every_member_first() {
        let pts: Vec<Vector3<f64>> =
            (0..500).map(|k| Vector3::new((k % 25) as f64 - 12.0, (k / 25) as f64 - 10.0, 10.0)).collect();
        // A member turned 80° sees most of the points close to its image plane.
        let members = [pose(-5.0, Vector3::new(1.0, 0.0, 0.0)), pose(80.0, Vector3::new(5.0, 0.0, 5.0))];
        let got = subsample_virtual_points(
            &pts,
            &members,
            &VirtualPointOptions::default(),
            &mut ChaCha8Rng::seed_from_u64(3),
        );
        assert_eq!(got.len(), 100);
        let unique: std::collections::BTreeSet<_> = got.iter().map(|p| (p.x as i64, p.y as i64)).collect();
        assert_eq!(unique.len(), 100, "drawn without replacement");
        let sin5 = 5f64.to_radians().sin();
        for m in &members {
            let valid = got.iter().filter(|p| valid_direction(&m.transform_point(p), sin5)).count();
            assert!(valid >= 5, "each member gets at least 5 valid points ({valid})");
        }
    }

    #[test]
    fn tracks_reproject_exactly_with_exact_poses_and_drop_a_wrong_member() {
        let scale = 2.5;
        let (rec, members) = model(scale);
        let pts: Vec<Vector3<f64>> = (0..50)
            .map(|k| Vector3::new(0.2 * (k % 10) as f64 - 1.0, 0.2 * (k / 10) as f64 - 0.5, 10.0) * scale)
            .collect();
        let star = StarVirtualPoints { center: 1, members: members.clone(), points: pts.clone() };
        let scales: BTreeMap<ImageId, f64> = [(1, scale)].into_iter().collect();
        let options = VirtualTrackOptions::default();
        let (tracks, stats) = build_virtual_tracks(&rec, &[star], &scales, &PairSupport::default(), &options);
        assert_eq!(stats.tracks, 50);
        assert_eq!(stats.angle_rejected, 0);
        for t in &tracks {
            assert_eq!(t.observations.len(), 3);
            for o in &t.observations {
                let xy = rec.cameras[&1].img_from_world(&rec.cam_from_world(o.image_id).unwrap(), &t.xyz).unwrap();
                assert!((xy - o.xy).norm() < 1e-9);
            }
        }
        // Member 3's local pose 2° off: its local observations fail the 0.5° test; the
        // global-conditioned 10 % keep it.
        let mut wrong = members.clone();
        wrong[2].1 = Rigid3::new(
            UnitQuaternion::from_euler_angles(0.0, 2f64.to_radians(), 0.0) * wrong[2].1.rotation,
            wrong[2].1.translation,
        );
        let star = StarVirtualPoints { center: 1, members: wrong, points: pts };
        let (tracks, stats) = build_virtual_tracks(&rec, &[star], &scales, &PairSupport::default(), &options);
        assert_eq!(stats.angle_rejected, 45);
        assert_eq!(tracks.iter().filter(|t| t.observations.iter().any(|o| o.image_id == 3)).count(), 5);
    }

    #[test]
    fn mixing_skips_pairs_that_sift_already_supports() {
        let (rec, members) = model(1.0);
        let pts: Vec<Vector3<f64>> = (0..40).map(|k| Vector3::new(0.05 * k as f64 - 1.0, 0.0, 10.0)).collect();
        let star = StarVirtualPoints { center: 1, members, points: pts };
        let scales: BTreeMap<ImageId, f64> = [(1, 1.0)].into_iter().collect();
        let build = |support: &PairSupport, options: &VirtualTrackOptions| {
            build_virtual_tracks(&rec, std::slice::from_ref(&star), &scales, support, options)
        };
        // Every pair well supported: no track is needed.
        let all = PairSupport::new([((1, 2), 600), ((1, 3), 600), ((2, 3), 600)]);
        let (tracks, stats) = build(&all, &VirtualTrackOptions::default());
        assert!(tracks.is_empty());
        assert_eq!(stats.supported_elsewhere, 40);
        // Pair (1, 3) at 500: tracks are added until it passes 512 (13 tracks).
        let weak = PairSupport::new([((1, 2), 600), ((1, 3), 500), ((2, 3), 600)]);
        let (tracks, _) = build(&weak, &VirtualTrackOptions::default());
        assert_eq!(tracks.len(), 13);
        // Per pair: the observations in member 2 (pair (1, 2) at 600) are left out, those in
        // member 3 (pair (1, 3) at 500) kept; the track-level rule then admits every track.
        let per_pair = VirtualTrackOptions { per_pair: true, ..VirtualTrackOptions::default() };
        let support = PairSupport::new([((1, 2), 600), ((1, 3), 500), ((2, 3), 0)]);
        let (tracks, stats) = build(&support, &per_pair);
        assert_eq!(stats.pair_supported_observations, 40);
        assert_eq!(tracks.len(), 13);
        assert!(tracks.iter().all(|t| t.observations.iter().all(|o| o.image_id != 2)));
        // The cap.
        let capped = VirtualTrackOptions { max_tracks: 7, ..VirtualTrackOptions::default() };
        let (tracks, _) = build(&PairSupport::default(), &capped);
        assert_eq!(tracks.len(), 7);
    }

    #[test]
    fn covisibility_and_points_chain_on_exact_depth() {
        // Centre and one member 1 unit apart over a plane at 10: covisible pixels exist and every
        // virtual point lies on the plane before noise.
        let maps = [plane(100, 80, 10.0), plane(100, 80, 10.0)];
        let poses = [Rigid3::identity(), pose(0.0, Vector3::new(1.0, 0.0, 0.0))];
        let views: Vec<DepthView> = maps
            .iter()
            .zip(poses)
            .map(|(d, p)| DepthView { cam_from_star: p, fx: 100.0, fy: 100.0, cx: 50.0, cy: 40.0, depth: d })
            .collect();
        let cov = star_covisibility(&views, &CovisibilityOptions::default());
        assert!(cov.overlap[1] > 0.85);
        let options = VirtualPointOptions { depth_noise_rel: 0.0, ..VirtualPointOptions::default() };
        let pts =
            virtual_points_from_depth(&views[0], &cov.center_covisible, &options, &mut ChaCha8Rng::seed_from_u64(0));
        assert!(!pts.is_empty());
        assert!(pts.iter().all(|p| (p.z - 10.0).abs() < 1e-6));
    }
}
