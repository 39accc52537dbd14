//! Registration of the images a finished model lacks against its 3D points (COLMAP's
//! `IncrementalMapper::RegisterNextImage` applied after a global mapper: GLOMAP has no such
//! step, so an image that rotation or similarity averaging dropped — too few edges, an outlier
//! scale — stays out of the model even when dozens of its keypoints match triangulated points).
//!
//! For an image `i` not registered in `rec`: every verified pair `(i, j)` with `j` registered
//! gives 2D–3D correspondences `x_i,k ↔ X_p` for each inlier match `(k, l)` whose keypoint `l`
//! of `j` observes point `p` (a keypoint that reaches several points keeps the one most matches
//! agree on, ties to the smaller point id). `cam_from_world` then comes from P3P + LO-RANSAC and
//! a robust refinement ([`estimate_absolute_pose`]) with the camera's intrinsics (the model's
//! refined ones when the camera is in it, else the graph's prior, only when it is a real prior).
//! The pose is kept with at least `min_num_inliers` inliers making up at least
//! `min_inlier_ratio` of the correspondences (COLMAP's `abs_pose_min_num_inliers = 30`,
//! `abs_pose_min_inlier_ratio = 0.25`).
//!
//! The image is added with its keypoints as `points2d` and no observations: the caller re-runs
//! the global refinement, which re-triangulates and adjusts with the new views.
//!
//! [`relocalize_images`] applies the same estimate to images the model *does* hold: a pose the
//! refinement left in a wrong basin (a group of views on a turntable arc started 20° off by
//! motion averaging with a wrong focal length) keeps few observations, while the 2D–3D
//! correspondences of its matches fit another pose far better. Measured on dtu_robot_vase
//! (seed 1): an image with 16 observations had 207 P3P inliers at a pose 17° away; correct
//! images gain at most 1.23× at under 0.1°.

use std::collections::BTreeMap;

use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;

use crate::geometry::absolute_pose::{estimate_absolute_pose, AbsolutePose, AbsolutePoseError, AbsolutePoseOptions};
use crate::scene::{Camera, CorrespondenceGraph, GraphImage, Image, ImageId, Point2D, Point3DId, Reconstruction};

/// Options of [`register_missing_images`].
#[derive(Debug, Clone, PartialEq)]
pub struct ImageRegistrationOptions {
    /// P3P RANSAC and refinement (`ransac.max_error` in pixels; COLMAP's mapper uses 12 px).
    pub absolute_pose: AbsolutePoseOptions,
    /// COLMAP's `abs_pose_min_num_inliers` (30).
    pub min_num_inliers: usize,
    /// COLMAP's `abs_pose_min_inlier_ratio` (0.25).
    pub min_inlier_ratio: f64,
    /// Seed of the RANSAC (combined with the image id).
    pub seed: u64,
}

impl Default for ImageRegistrationOptions {
    fn default() -> Self {
        Self { absolute_pose: AbsolutePoseOptions::default(), min_num_inliers: 30, min_inlier_ratio: 0.25, seed: 0 }
    }
}

/// What happened to one candidate image.
#[derive(Debug, Clone, PartialEq)]
pub struct RegistrationAttempt {
    pub image_id: ImageId,
    pub name: String,
    /// 2D–3D correspondences found through the verified matches.
    pub num_correspondences: usize,
    /// P3P inliers (0 when RANSAC failed).
    pub num_inliers: usize,
    /// Registered (pose set in the model); otherwise `reason` says why not.
    pub registered: bool,
    pub reason: String,
}

/// The 2D–3D correspondences of image `image_id` with the points of `rec` (see the module
/// documentation): `(keypoint index, point id)`, ascending by keypoint.
pub fn correspondences_2d_3d(
    rec: &Reconstruction,
    graph: &CorrespondenceGraph,
    image_id: ImageId,
) -> Vec<(usize, Point3DId)> {
    let mut votes: BTreeMap<usize, BTreeMap<Point3DId, usize>> = BTreeMap::new();
    let num_keypoints = graph.images.get(&image_id).map_or(0, |im| im.keypoints.len());
    for (pair, g) in &graph.pairs {
        let (other, mine_first) = if pair.first == image_id {
            (pair.second, true)
        } else if pair.second == image_id {
            (pair.first, false)
        } else {
            continue;
        };
        if !rec.is_registered(other) {
            continue;
        }
        let Some(other_image) = rec.images.get(&other) else { continue };
        for m in &g.inlier_matches {
            let (mine, theirs) = if mine_first { (m[0], m[1]) } else { (m[1], m[0]) };
            // A match naming a keypoint the image does not have (a damaged database) is skipped,
            // as the track builder does.
            if mine as usize >= num_keypoints {
                continue;
            }
            let Some(p) = other_image.points2d.get(theirs as usize).and_then(|p| p.point3d_id) else { continue };
            if rec.points3d.contains_key(&p) {
                *votes.entry(mine as usize).or_default().entry(p).or_default() += 1;
            }
        }
    }
    votes
        .into_iter()
        .filter_map(|(k, v)| {
            // Most votes, then the smaller id (BTreeMap order makes the tie-break deterministic).
            v.into_iter().max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0))).map(|(p, _)| (k, p))
        })
        .collect()
}

/// P3P + LO-RANSAC + refinement of `cam_from_world` for `image` from its 2D–3D
/// correspondences `corr` with the points of `rec`; the RANSAC is seeded by the options' seed
/// and the image id.
fn pose_from_correspondences(
    rec: &Reconstruction,
    image: &GraphImage,
    camera: &Camera,
    corr: &[(usize, Point3DId)],
    options: &ImageRegistrationOptions,
) -> Result<AbsolutePose, AbsolutePoseError> {
    let xy: Vec<Vector2<f64>> = corr.iter().map(|&(k, _)| image.keypoints[k]).collect();
    let xyz: Vec<Vector3<f64>> = corr.iter().map(|&(_, p)| rec.points3d[&p].xyz).collect();
    let mut pnp = options.absolute_pose.clone();
    pnp.ransac.random_seed = options.seed ^ u64::from(image.image_id).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    pnp.min_num_inliers = options.min_num_inliers;
    estimate_absolute_pose(camera, &xy, &xyz, &pnp)
}

/// Registers each of `candidates` (images of `graph`) that `rec` does not hold registered;
/// returns one attempt per candidate, in the order given. Registered images are added to
/// `rec` (or their frame's pose set) with no observations.
pub fn register_missing_images(
    rec: &mut Reconstruction,
    graph: &CorrespondenceGraph,
    candidates: &[ImageId],
    options: &ImageRegistrationOptions,
) -> Vec<RegistrationAttempt> {
    let mut out = Vec::with_capacity(candidates.len());
    for &image_id in candidates {
        let Some(gimage) = graph.images.get(&image_id) else { continue };
        let mut attempt = RegistrationAttempt {
            image_id,
            name: gimage.name.clone(),
            num_correspondences: 0,
            num_inliers: 0,
            registered: false,
            reason: String::new(),
        };
        if rec.is_registered(image_id) {
            continue;
        }
        let camera = match (rec.cameras.get(&gimage.camera_id), graph.cameras.get(&gimage.camera_id)) {
            (Some(c), _) => c.clone(),
            (None, Some(c)) if c.has_prior_focal_length => c.clone(),
            _ => {
                attempt.reason = "its camera is not in the model and has no prior focal length".into();
                out.push(attempt);
                continue;
            }
        };
        let corr = correspondences_2d_3d(rec, graph, image_id);
        attempt.num_correspondences = corr.len();
        if corr.len() < options.min_num_inliers {
            attempt.reason =
                format!("{} 2D-3D correspondences with the model (< {})", corr.len(), options.min_num_inliers);
            out.push(attempt);
            continue;
        }
        match pose_from_correspondences(rec, gimage, &camera, &corr, options) {
            Ok(pose) => {
                attempt.num_inliers = pose.num_inliers;
                let ratio = pose.num_inliers as f64 / corr.len() as f64;
                if pose.num_inliers < options.min_num_inliers || ratio < options.min_inlier_ratio {
                    attempt.reason = format!(
                        "{} of {} correspondences fit one pose (need {} and {:.0}%)",
                        pose.num_inliers,
                        corr.len(),
                        options.min_num_inliers,
                        100.0 * options.min_inlier_ratio
                    );
                } else {
                    rec.cameras.entry(camera.camera_id).or_insert(camera);
                    let registered_in_place =
                        rec.images.contains_key(&image_id) && rec.set_cam_from_world(image_id, pose.cam_from_world);
                    if !registered_in_place {
                        rec.images.remove(&image_id);
                        let image = Image {
                            image_id,
                            name: gimage.name.clone(),
                            camera_id: gimage.camera_id,
                            frame_id: image_id,
                            points2d: gimage.keypoints.iter().map(|&xy| Point2D { xy, point3d_id: None }).collect(),
                        };
                        rec.add_image_with_trivial_frame(image, Some(pose.cam_from_world));
                    }
                    attempt.registered = true;
                }
            }
            Err(e) => attempt.reason = format!("no pose from {} correspondences: {e}", corr.len()),
        }
        out.push(attempt);
    }
    out
}

/// Options of [`relocalize_images`].
#[derive(Debug, Clone, PartialEq)]
pub struct RelocalizationOptions {
    /// The pose estimate (its `min_num_inliers` and `min_inlier_ratio` apply as well).
    pub registration: ImageRegistrationOptions,
    /// A new pose must have at least this many times the image's current observations as
    /// inliers (1.25; correct images measured at ≤ 1.23 with under 0.1° of change).
    pub min_inlier_gain: f64,
    /// …and differ from the current pose by at least this rotation (degrees, 1°); a smaller
    /// change is left to the bundle adjustment.
    pub min_rotation_change_deg: f64,
    /// …and by at most this rotation (degrees, 45°). A larger turn is not a refinement left in a
    /// wrong basin (measured 1.4–40°) but a symmetry: on a courtyard of four identical facades
    /// the repeated texture makes a view's matches fit its 90° / 180° twins better once its own
    /// points are few, and moving the views there folded the model (bench/hybrid: AUC@1 47 →
    /// 11). The global structure (view graph, pair scores, covisibility) decides those.
    pub max_rotation_change_deg: f64,
}

impl Default for RelocalizationOptions {
    fn default() -> Self {
        Self {
            registration: ImageRegistrationOptions::default(),
            min_inlier_gain: 1.25,
            min_rotation_change_deg: 1.0,
            max_rotation_change_deg: 45.0,
        }
    }
}

/// One image whose pose [`relocalize_images`] replaced.
#[derive(Debug, Clone, PartialEq)]
pub struct Relocalization {
    pub image_id: ImageId,
    pub name: String,
    /// Observations of the image in the model before.
    pub num_observations: usize,
    pub num_correspondences: usize,
    /// P3P inliers of the new pose.
    pub num_inliers: usize,
    /// Rotation between the old and the new pose (degrees).
    pub rotation_change_deg: f64,
}

/// Re-estimates the pose of every registered image of `rec` from its 2D–3D correspondences
/// with the model's points (see the module documentation) and replaces it where the estimate
/// has at least `min_inlier_gain` × the image's observations as inliers and turns the camera by
/// at least `min_rotation_change_deg` and at most `max_rotation_change_deg`. All estimates use the model as it was on entry; the
/// replaced poses are then set together. The caller re-runs the global refinement, which
/// re-triangulates every track at the new poses. Returns the replacements, ascending by image.
pub fn relocalize_images(
    rec: &mut Reconstruction,
    graph: &CorrespondenceGraph,
    options: &RelocalizationOptions,
) -> Vec<Relocalization> {
    let reg = &options.registration;
    let ids = rec.registered_image_ids();
    let rec_ref = &*rec;
    let moves: Vec<(Relocalization, crate::scene::Rigid3)> = ids
        .par_iter()
        .filter_map(|&image_id| {
            let image = rec_ref.images.get(&image_id)?;
            let gimage = graph.images.get(&image_id)?;
            let camera = rec_ref.cameras.get(&image.camera_id)?;
            let current = rec_ref.cam_from_world(image_id)?;
            let num_observations = image.points2d.iter().filter(|p| p.point3d_id.is_some()).count();
            let corr = correspondences_2d_3d(rec_ref, graph, image_id);
            let needed = (options.min_inlier_gain * num_observations as f64).max(reg.min_num_inliers as f64);
            if (corr.len() as f64) < needed {
                return None;
            }
            let pose = pose_from_correspondences(rec_ref, gimage, camera, &corr, reg).ok()?;
            let rotation_change_deg = pose.cam_from_world.rotation.angle_to(&current.rotation).to_degrees();
            let enough = (pose.num_inliers as f64) >= needed
                && pose.num_inliers as f64 >= reg.min_inlier_ratio * corr.len() as f64
                && rotation_change_deg >= options.min_rotation_change_deg
                && rotation_change_deg <= options.max_rotation_change_deg;
            enough.then(|| {
                (
                    Relocalization {
                        image_id,
                        name: image.name.clone(),
                        num_observations,
                        num_correspondences: corr.len(),
                        num_inliers: pose.num_inliers,
                        rotation_change_deg,
                    },
                    pose.cam_from_world,
                )
            })
        })
        .collect();
    let mut out = Vec::with_capacity(moves.len());
    for (r, pose) in moves {
        if rec.set_cam_from_world(r.image_id, pose) {
            out.push(r);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::config::TwoViewGeometryConfig;
    use crate::pipeline::stages::ImagePair;
    use crate::scene::{Camera, CameraModelId, GraphImage, PairGeometry, Point3D, Rigid3, TrackElement};
    use nalgebra::UnitQuaternion;

    fn camera() -> Camera {
        Camera {
            camera_id: 1,
            model: CameraModelId::SimplePinhole,
            width: 640,
            height: 480,
            params: vec![500.0, 320.0, 240.0],
            has_prior_focal_length: false,
        }
    }

    fn pose(k: usize) -> Rigid3 {
        let a = 0.15 * k as f64;
        let r = UnitQuaternion::from_euler_angles(0.0, a, 0.0);
        Rigid3::new(r, -(r * Vector3::new(0.8 * k as f64, 0.0, 0.0)))
    }

    /// Three views of a point cloud; the model holds views 1 and 2 with the points triangulated,
    /// view 3 is matched to both but left out. Registration recovers its true pose.
    fn scene(outliers: usize) -> (Reconstruction, CorrespondenceGraph) {
        let cam = camera();
        let mut points = Vec::new();
        let mut s = 7u64;
        let mut next = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..200 {
            points.push(Vector3::new(4.0 * next() - 1.0, 3.0 * next() - 1.5, 6.0 + 4.0 * next()));
        }
        let mut graph = CorrespondenceGraph::default();
        graph.cameras.insert(1, cam.clone());
        for k in 0..3u32 {
            let p = pose(k as usize);
            let mut kps: Vec<Vector2<f64>> =
                points.iter().map(|x| cam.img_from_cam(&p.transform_point(x)).expect("in front")).collect();
            if k == 2 {
                for kp in kps.iter_mut().take(outliers) {
                    *kp = Vector2::new(640.0 * next(), 480.0 * next());
                }
            }
            graph
                .images
                .insert(k + 1, GraphImage { image_id: k + 1, name: format!("{k}.png"), camera_id: 1, keypoints: kps });
        }
        let all: Vec<[u32; 2]> = (0..points.len() as u32).map(|i| [i, i]).collect();
        for (a, b) in [(1, 2), (1, 3), (2, 3)] {
            graph.pairs.insert(
                ImagePair::new(a, b),
                PairGeometry {
                    config: TwoViewGeometryConfig::Calibrated,
                    num_matches: all.len(),
                    inlier_matches: all.clone(),
                    cam2_from_cam1: None,
                    score: 1.0,
                    fundamental: None,
                },
            );
        }
        let mut rec = Reconstruction::new();
        rec.cameras.insert(1, cam);
        for k in 0..2u32 {
            let g = &graph.images[&(k + 1)];
            let image = Image {
                image_id: k + 1,
                name: g.name.clone(),
                camera_id: 1,
                frame_id: k + 1,
                points2d: g
                    .keypoints
                    .iter()
                    .enumerate()
                    .map(|(i, &xy)| Point2D { xy, point3d_id: Some(i as u64 + 1) })
                    .collect(),
            };
            rec.add_image_with_trivial_frame(image, Some(pose(k as usize)));
        }
        for (i, x) in points.iter().enumerate() {
            rec.points3d.insert(
                i as u64 + 1,
                Point3D {
                    xyz: *x,
                    color: [0; 3],
                    error: 0.0,
                    track: vec![
                        TrackElement { image_id: 1, point2d_idx: i as u32 },
                        TrackElement { image_id: 2, point2d_idx: i as u32 },
                    ],
                },
            );
        }
        (rec, graph)
    }

    #[test]
    fn a_left_out_view_is_registered_at_its_true_pose() {
        let (mut rec, graph) = scene(60);
        assert_eq!(correspondences_2d_3d(&rec, &graph, 3).len(), 200);
        let attempts = register_missing_images(&mut rec, &graph, &[3, 1], &ImageRegistrationOptions::default());
        assert_eq!(attempts.len(), 1, "registered images are not candidates: {attempts:?}");
        let a = &attempts[0];
        assert!(a.registered, "{a:?}");
        assert_eq!(a.num_inliers, 140, "{a:?}");
        let got = rec.cam_from_world(3).unwrap();
        let truth = pose(2);
        assert!((got.translation - truth.translation).norm() < 1e-6, "{got:?} vs {truth:?}");
        assert!(got.rotation.angle_to(&truth.rotation) < 1e-8);
        assert_eq!(rec.images[&3].points2d.len(), 200);
        assert!(rec.images[&3].points2d.iter().all(|p| p.point3d_id.is_none()));
        assert!(rec.check_consistency().is_ok());
    }

    #[test]
    fn too_few_consistent_correspondences_leave_the_view_out_with_a_reason() {
        // 170 of 200 keypoints moved to random places: 30 inliers, 15% < 25%.
        let (mut rec, graph) = scene(170);
        let attempts = register_missing_images(&mut rec, &graph, &[3], &ImageRegistrationOptions::default());
        assert!(!attempts[0].registered && !attempts[0].reason.is_empty(), "{attempts:?}");
        assert!(!rec.is_registered(3) && !rec.images.contains_key(&3));
        // Matches naming keypoints the image lacks are skipped, not indexed.
        let (rec, mut graph) = scene(0);
        let bad = graph.pairs.get_mut(&ImagePair::new(1, 3)).unwrap();
        bad.inlier_matches.push([0, 5000]);
        assert_eq!(correspondences_2d_3d(&rec, &graph, 3).len(), 200);
        // Without triangulated points there is nothing to register against.
        let (mut rec, graph) = scene(0);
        rec.points3d.clear();
        let attempts = register_missing_images(&mut rec, &graph, &[3], &ImageRegistrationOptions::default());
        assert!(!attempts[0].registered && attempts[0].reason.contains("0 2D-3D"), "{attempts:?}");
    }

    /// `scene(0)` with view 3 registered (no observations) at its true pose turned by `deg`.
    fn scene_with_view_3_turned(deg: f64) -> (Reconstruction, CorrespondenceGraph) {
        let (mut rec, graph) = scene(0);
        let g = &graph.images[&3];
        let image = Image {
            image_id: 3,
            name: g.name.clone(),
            camera_id: 1,
            frame_id: 3,
            points2d: g.keypoints.iter().map(|&xy| Point2D { xy, point3d_id: None }).collect(),
        };
        let truth = pose(2);
        let turn = UnitQuaternion::from_euler_angles(deg.to_radians(), 0.0, 0.0);
        rec.add_image_with_trivial_frame(image, Some(Rigid3::new(turn * truth.rotation, truth.translation)));
        (rec, graph)
    }

    #[test]
    fn a_view_in_a_wrong_basin_is_moved_to_the_pose_its_matches_fit() {
        let (mut rec, graph) = scene_with_view_3_turned(10.0);
        let moved = relocalize_images(&mut rec, &graph, &RelocalizationOptions::default());
        // Views 1 and 2 already explain all their correspondences: they stay.
        assert_eq!(moved.len(), 1, "{moved:?}");
        let m = &moved[0];
        assert_eq!((m.image_id, m.num_observations, m.num_correspondences, m.num_inliers), (3, 0, 200, 200));
        assert!((m.rotation_change_deg - 10.0).abs() < 1e-6, "{m:?}");
        let got = rec.cam_from_world(3).unwrap();
        let truth = pose(2);
        assert!((got.translation - truth.translation).norm() < 1e-6 && got.rotation.angle_to(&truth.rotation) < 1e-8);
        assert_eq!(rec.cam_from_world(1), Some(pose(0)));
        assert!(rec.check_consistency().is_ok());
    }

    #[test]
    fn a_small_change_or_a_small_gain_leaves_the_pose_to_the_bundle_adjustment() {
        // 0.5° is below min_rotation_change_deg.
        let (mut rec, graph) = scene_with_view_3_turned(0.5);
        let before = rec.cam_from_world(3);
        assert!(relocalize_images(&mut rec, &graph, &RelocalizationOptions::default()).is_empty());
        assert_eq!(rec.cam_from_world(3), before);
        // 10° away but the gain asked for is more than the correspondences can give.
        let (mut rec, graph) = scene_with_view_3_turned(10.0);
        let options = RelocalizationOptions {
            registration: ImageRegistrationOptions { min_num_inliers: 201, ..ImageRegistrationOptions::default() },
            ..RelocalizationOptions::default()
        };
        assert!(relocalize_images(&mut rec, &graph, &options).is_empty());
        // 10° away but beyond a 5° cap (a turn that large is taken for a symmetry).
        let (mut rec, graph) = scene_with_view_3_turned(10.0);
        let options = RelocalizationOptions { max_rotation_change_deg: 5.0, ..RelocalizationOptions::default() };
        assert!(relocalize_images(&mut rec, &graph, &options).is_empty());
    }
}
