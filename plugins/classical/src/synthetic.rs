//! A synthetic [`CorrespondenceGraph`] with known poses, for the tests and the timing example.
//!
//! Points are uniform in the box `[-8, 8] × [-3, 3] × [-1.5, 1.5]`; camera `k` of `n` sits at
//! `x = -spread + 2 spread k / (n - 1)`, `y ∈ ±0.3`, `z = -8 ± 0.5`, looking along `+z` with a
//! small random rotation (yaw ±5°, pitch and roll ±3°). A camera observes every point that
//! projects inside its image (Gaussian pixel noise `noise_px`); keypoints are shuffled per image.
//! Every pair sharing points gets those matches as inliers (plus `outlier_fraction` random
//! wrong matches) and its exact relative pose with unit translation, rotated by
//! `relative_rotation_noise_deg` about a random axis.

use std::collections::BTreeMap;

use gluemap_core::geometry::config::TwoViewGeometryConfig;
use gluemap_core::pipeline::stages::ImagePair;
use gluemap_core::scene::{Camera, CameraModelId, CorrespondenceGraph, GraphImage, ImageId, PairGeometry, Rigid3};
use nalgebra::{UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What to generate (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticSceneOptions {
    pub num_images: usize,
    pub num_points: usize,
    pub width: u64,
    pub height: u64,
    pub focal_length: f64,
    /// `SimplePinhole` or `SimpleRadial` (then with radial coefficient `radial`).
    pub model: CameraModelId,
    pub radial: f64,
    pub noise_px: f64,
    pub relative_rotation_noise_deg: f64,
    pub outlier_fraction: f64,
    /// Half-extent of the camera row along x.
    pub spread: f64,
    pub seed: u64,
}

impl Default for SyntheticSceneOptions {
    fn default() -> Self {
        Self {
            num_images: 10,
            num_points: 1500,
            width: 640,
            height: 480,
            focal_length: 500.0,
            model: CameraModelId::SimpleRadial,
            radial: -0.03,
            noise_px: 0.5,
            relative_rotation_noise_deg: 0.05,
            outlier_fraction: 0.0,
            spread: 3.0,
            seed: 1,
        }
    }
}

/// The graph and the true `cam_from_world` of every image (image ids `1..=num_images`).
#[derive(Debug, Clone)]
pub struct SyntheticScene {
    pub graph: CorrespondenceGraph,
    pub cams_from_world: BTreeMap<ImageId, Rigid3>,
}

impl SyntheticScene {
    /// The true `cam_b_from_cam_a`.
    pub fn true_relative_pose(&self, a: ImageId, b: ImageId) -> Option<Rigid3> {
        Some(*self.cams_from_world.get(&b)? * self.cams_from_world.get(&a)?.inverse())
    }
}

fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

fn random_rotation(rng: &mut ChaCha8Rng, angle_deg: f64) -> UnitQuaternion<f64> {
    let axis = Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng));
    match nalgebra::Unit::try_new(axis, 1e-9) {
        Some(a) => UnitQuaternion::from_axis_angle(&a, angle_deg.to_radians()),
        None => UnitQuaternion::identity(),
    }
}

/// Builds the scene (deterministic in `options.seed`).
pub fn build_synthetic_scene(options: &SyntheticSceneOptions) -> SyntheticScene {
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let points: Vec<Vector3<f64>> = (0..options.num_points)
        .map(|_| Vector3::new(rng.random_range(-8.0..8.0), rng.random_range(-3.0..3.0), rng.random_range(-1.5..1.5)))
        .collect();
    let mut camera = Camera::new(1, options.model, options.focal_length, options.width, options.height);
    if options.model == CameraModelId::SimpleRadial {
        camera.params[3] = options.radial;
    }
    let mut graph = CorrespondenceGraph::default();
    graph.cameras.insert(1, camera.clone());
    let mut cams_from_world = BTreeMap::new();
    // Per image: point index → keypoint index.
    let mut keypoint_of: BTreeMap<ImageId, Vec<Option<u32>>> = BTreeMap::new();
    let n = options.num_images.max(1);
    for k in 0..n {
        let id = k as ImageId + 1;
        let x = if n > 1 { -options.spread + 2.0 * options.spread * k as f64 / (n - 1) as f64 } else { 0.0 };
        let centre = Vector3::new(x, rng.random_range(-0.3..0.3), -8.0 + rng.random_range(-0.5..0.5));
        let world_from_cam = UnitQuaternion::from_euler_angles(
            rng.random_range(-3.0f64..3.0).to_radians(),
            rng.random_range(-5.0f64..5.0).to_radians(),
            rng.random_range(-3.0f64..3.0).to_radians(),
        );
        let cam_from_world = Rigid3::new(world_from_cam.inverse(), -(world_from_cam.inverse() * centre));
        let mut visible: Vec<(usize, Vector2<f64>)> = Vec::new();
        for (pi, p) in points.iter().enumerate() {
            let Some(px) = camera.img_from_world(&cam_from_world, p) else { continue };
            let noisy = px + Vector2::new(gaussian(&mut rng), gaussian(&mut rng)) * options.noise_px;
            if noisy[0] >= 0.0 && noisy[1] >= 0.0 && noisy[0] < options.width as f64 && noisy[1] < options.height as f64
            {
                visible.push((pi, noisy));
            }
        }
        // Fisher–Yates shuffle of the keypoint order.
        for i in (1..visible.len()).rev() {
            let j = rng.random_range(0..=i);
            visible.swap(i, j);
        }
        let mut map = vec![None; points.len()];
        for (kp, (pi, _)) in visible.iter().enumerate() {
            map[*pi] = Some(kp as u32);
        }
        keypoint_of.insert(id, map);
        graph.images.insert(
            id,
            GraphImage {
                image_id: id,
                name: format!("{id:04}.png"),
                camera_id: 1,
                keypoints: visible.into_iter().map(|(_, xy)| xy).collect(),
            },
        );
        cams_from_world.insert(id, cam_from_world);
    }
    let ids: Vec<ImageId> = graph.images.keys().copied().collect();
    for (ai, &a) in ids.iter().enumerate() {
        for &b in &ids[ai + 1..] {
            let (ka, kb) = (&keypoint_of[&a], &keypoint_of[&b]);
            let mut matches: Vec<[u32; 2]> = ka.iter().zip(kb).filter_map(|(x, y)| Some([(*x)?, (*y)?])).collect();
            if matches.is_empty() {
                continue;
            }
            let num_outliers = (matches.len() as f64 * options.outlier_fraction).round() as usize;
            let (na, nb) = (graph.images[&a].keypoints.len() as u32, graph.images[&b].keypoints.len() as u32);
            for _ in 0..num_outliers {
                matches.push([rng.random_range(0..na), rng.random_range(0..nb)]);
            }
            let truth = cams_from_world[&b] * cams_from_world[&a].inverse();
            let noise = random_rotation(&mut rng, options.relative_rotation_noise_deg);
            let pose = Rigid3::new(noise * truth.rotation, truth.translation.normalize());
            graph.pairs.insert(
                ImagePair::new(a, b),
                PairGeometry {
                    config: TwoViewGeometryConfig::Calibrated,
                    num_matches: matches.len(),
                    inlier_matches: matches,
                    cam2_from_cam1: Some(pose),
                    score: 1.0,
                    fundamental: None,
                },
            );
        }
    }
    SyntheticScene { graph, cams_from_world }
}
