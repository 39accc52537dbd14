//! Synthetic star sets from a ground-truth model (seeded, deterministic), and small synthetic
//! ground-truth scenes (cameras on a ring or a grid looking at a scene).
//!
//! # Stars
//!
//! Every registered image `i` is the centre of a star with its (up to) `max_neighbors`
//! neighbours of highest overlap `o_ij > min_overlap` (paper §3.2's cap of 25):
//!
//! * **Overlap.** With tracks in the model: covisibility, `|P_i ∩ P_j| / min(|P_i|, |P_j|)` over
//!   the observed 3D points. Without: a footprint proxy — each camera looks at
//!   `a_i = c_i + D_i z_i` (`z_i` its optical axis, `D_i` the median depth of the model's points
//!   within 45° of the axis, else 5 × the median nearest-camera distance), and
//!   `o_ij = max(0, z_i·z_j) · max(0, 1 − ‖a_i − a_j‖ / r)`, `r = ½(D_i + D_j) · w / (2f)`
//!   (the footprint half-width of camera i).
//! * **Triangulation angle** of edge `i → j`: the angle at `a_i` between `c_i` and `c_j`.
//! * **Poses.** The star frame is the centre's camera frame in star units: star `l` has an
//!   unknown scale `s_l`, log-uniform in `scale_range` (×0.1–×10), so member `j` sits at
//!   `p_j = s_l R_i (c_j − c_i)` with rotation `R_ij = R_j R_iᵀ`.
//! * **Noise** (each a zero-mean Gaussian angle with the given standard deviation about a
//!   uniformly random axis): rotation noise left-multiplies `R_ij`; direction noise rotates
//!   `p_j` about an axis ⊥ `p_j`; `baseline_noise_rel` scales `‖p_j‖` by `1 + N(0, σ²)`; focal
//!   noise multiplies the focal length by `1 + N(0, σ²)`.
//! * **Outlier stars** (a fraction, at least one when the fraction is > 0 and there are ≥ 10
//!   stars): every member gets a uniformly random rotation and a random direction (length kept).
//! * **Swapped members** (Doppelganger-like, a fraction of the stars with ≥ 2 members): two
//!   members of the star exchange their poses.

use std::collections::{BTreeMap, HashMap};

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::intrinsics_averaging::IntrinsicsSample;
use super::star::{LocalStar, StarImage, StarSet, StarView};
use super::EstimatorError;
use crate::scene::{Camera, CameraModelId, Image, ImageId, Point3D, Reconstruction, Rigid3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StarSimulationOptions {
    pub max_neighbors: usize,
    pub min_overlap: f64,
    pub rotation_noise_deg: f64,
    pub direction_noise_deg: f64,
    pub baseline_noise_rel: f64,
    pub focal_noise_rel: f64,
    /// Per-star scales are drawn log-uniformly from `[lo, hi]`.
    pub scale_range: (f64, f64),
    pub outlier_star_fraction: f64,
    pub swapped_member_fraction: f64,
    pub seed: u64,
}

impl Default for StarSimulationOptions {
    fn default() -> Self {
        Self {
            max_neighbors: 25,
            min_overlap: 0.05,
            rotation_noise_deg: 0.0,
            direction_noise_deg: 0.0,
            baseline_noise_rel: 0.0,
            focal_noise_rel: 0.0,
            scale_range: (0.1, 10.0),
            outlier_star_fraction: 0.0,
            swapped_member_fraction: 0.0,
            seed: 1,
        }
    }
}

/// A simulated star set with what was done to it.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedStars {
    pub stars: StarSet,
    /// True `s_l` of every star.
    pub scales: Vec<f64>,
    pub outlier_stars: Vec<usize>,
    /// `(star, image a, image b)` whose poses were exchanged.
    pub swapped: Vec<(usize, ImageId, ImageId)>,
}

/// Zero-mean Gaussian noise of one simulated member pose (see the module docs). Shared by
/// [`simulate_stars`] and the simulated feedforward backend (`gluemap-synthetic`), so both use
/// one noise model.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseNoise {
    /// Standard deviation (degrees) of the rotation-noise angle, about a uniformly random axis.
    pub rotation_noise_deg: f64,
    /// Standard deviation (degrees) of the rotation of the member's position about an axis ⊥ it.
    pub direction_noise_deg: f64,
    /// The baseline `‖p‖` is multiplied by `max(0.05, 1 + N(0, σ²))`.
    pub baseline_noise_rel: f64,
    /// The focal length is multiplied by `1 + N(0, σ²)`.
    pub focal_noise_rel: f64,
}

impl PoseNoise {
    /// Every standard deviation multiplied by `k` (a per-star difficulty factor).
    pub fn scaled(&self, k: f64) -> Self {
        Self {
            rotation_noise_deg: self.rotation_noise_deg * k,
            direction_noise_deg: self.direction_noise_deg * k,
            baseline_noise_rel: self.baseline_noise_rel * k,
            focal_noise_rel: self.focal_noise_rel * k,
        }
    }
}

/// Perturbs one member's relative pose: `rel = R_ij` (`cam_j_from_cam_i`) and its position
/// `p = s R_i (c_j − c_i)` in the centre frame. Rotation noise left-multiplies `rel`, direction
/// noise rotates `p` about an axis ⊥ `p`, baseline noise scales `‖p‖` (in this order; the random
/// draws happen in this order too, which keeps seeded outputs stable).
pub fn perturb_member_pose(
    rng: &mut ChaCha8Rng,
    rel: UnitQuaternion<f64>,
    p: Vector3<f64>,
    noise: &PoseNoise,
) -> (UnitQuaternion<f64>, Vector3<f64>) {
    let rel = noise_rotation(rng, noise.rotation_noise_deg) * rel;
    let mut p = perturb_direction(rng, &p, noise.direction_noise_deg);
    if noise.baseline_noise_rel > 0.0 {
        p *= (1.0 + noise.baseline_noise_rel * gaussian(rng)).max(0.05);
    }
    (rel, p)
}

/// An outlier member: a uniformly random rotation and a uniformly random direction of the same
/// length as `p`.
pub fn outlier_member_pose(rng: &mut ChaCha8Rng, p: &Vector3<f64>) -> (UnitQuaternion<f64>, Vector3<f64>) {
    let rel = random_rotation(rng);
    (rel, random_unit(rng) * p.norm())
}

/// A focal length `f · (1 + N(0, σ²))` with `σ = noise.focal_noise_rel`.
pub fn perturb_focal(rng: &mut ChaCha8Rng, focal: f64, noise: &PoseNoise) -> f64 {
    focal * (1.0 + noise.focal_noise_rel * gaussian(rng))
}

/// A Gaussian angle (radians) with standard deviation `sigma_deg`, about a random unit axis.
fn noise_rotation(rng: &mut ChaCha8Rng, sigma_deg: f64) -> UnitQuaternion<f64> {
    if sigma_deg <= 0.0 {
        return UnitQuaternion::identity();
    }
    let axis = random_unit(rng);
    UnitQuaternion::from_scaled_axis(axis * gaussian(rng) * sigma_deg.to_radians())
}

/// A standard normal sample (Box–Muller).
pub fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A uniformly distributed unit vector.
pub fn random_unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng));
        let n = v.norm();
        if n > 1e-9 {
            return v / n;
        }
    }
}

/// A uniformly distributed rotation (normalised Gaussian quaternion).
pub fn random_rotation(rng: &mut ChaCha8Rng) -> UnitQuaternion<f64> {
    let q = nalgebra::Quaternion::new(gaussian(rng), gaussian(rng), gaussian(rng), gaussian(rng));
    UnitQuaternion::from_quaternion(q)
}

/// Rotates `v` by a Gaussian angle about a random axis perpendicular to it.
fn perturb_direction(rng: &mut ChaCha8Rng, v: &Vector3<f64>, sigma_deg: f64) -> Vector3<f64> {
    if sigma_deg <= 0.0 || v.norm() == 0.0 {
        return *v;
    }
    let d = v.normalize();
    let mut axis = random_unit(rng).cross(&d);
    while axis.norm() < 1e-9 {
        axis = random_unit(rng).cross(&d);
    }
    UnitQuaternion::from_scaled_axis(axis.normalize() * gaussian(rng) * sigma_deg.to_radians()) * v
}

/// One registered camera as the overlap model sees it.
#[derive(Debug, Clone)]
pub struct ViewInfo {
    pub id: ImageId,
    pub center: Vector3<f64>,
    /// Optical axis in world coordinates.
    pub axis: Vector3<f64>,
    pub pose: Rigid3,
    /// Scene depth along the axis (see the module docs).
    pub depth: f64,
    /// Half the longer image side over the focal length (footprint half-width per unit depth).
    pub half_width: f64,
    pub focal: f64,
    pub principal_point: [f64; 2],
}

/// The overlap and triangulation-angle model of the module docs over the registered images of
/// a ground-truth model: covisibility when the model has tracks, else the footprint proxy.
#[derive(Debug, Clone)]
pub struct ViewGeometry {
    pub views: Vec<ViewInfo>,
    index: HashMap<ImageId, usize>,
    /// Per view, covisibility overlap with the other views (tracks only).
    covisibility: Option<Vec<HashMap<usize, f64>>>,
}

impl ViewGeometry {
    /// Builds the model. `view_depths` (optional, e.g. median rendered depths) replaces the
    /// point-based depth `D_i` of the images it names.
    pub fn new(gt: &Reconstruction, view_depths: Option<&HashMap<ImageId, f64>>) -> Result<Self, EstimatorError> {
        let ids = gt.registered_image_ids();
        if ids.len() < 2 {
            return Err(EstimatorError::InvalidInput(format!(
                "the model has {} registered images, need at least 2",
                ids.len()
            )));
        }
        let mut views: Vec<ViewInfo> = Vec::with_capacity(ids.len());
        for &id in &ids {
            let pose =
                gt.cam_from_world(id).ok_or_else(|| EstimatorError::InvalidInput(format!("image {id} has no pose")))?;
            let im = &gt.images[&id];
            let cam = gt.cameras.get(&im.camera_id).ok_or_else(|| {
                EstimatorError::InvalidInput(format!("image {id} refers to missing camera {}", im.camera_id))
            })?;
            let focal = cam.mean_focal_length();
            if !(focal.is_finite() && focal > 0.0) {
                return Err(EstimatorError::InvalidInput(format!("camera {} has focal length {focal}", cam.camera_id)));
            }
            let axis = pose.rotation.inverse() * Vector3::z();
            views.push(ViewInfo {
                id,
                center: pose.center(),
                axis,
                pose,
                depth: 0.0,
                half_width: cam.width.max(cam.height) as f64 / (2.0 * focal),
                focal,
                principal_point: cam.principal_point(),
            });
        }
        let n = views.len();
        let needs_depth =
            |id: ImageId| view_depths.and_then(|d| d.get(&id)).is_none_or(|d| !(d.is_finite() && *d > 0.0));
        if views.iter().any(|v| needs_depth(v.id)) {
            // Depths from points within 45° of the axis; else 5 × the median nearest-camera distance.
            let pts: Vec<Vector3<f64>> = gt.points3d.values().map(|p| p.xyz).collect();
            let mut nn: Vec<f64> = Vec::with_capacity(n);
            for a in 0..n {
                let mut best = f64::INFINITY;
                for b in 0..n {
                    if a != b {
                        best = best.min((views[a].center - views[b].center).norm());
                    }
                }
                nn.push(best);
            }
            nn.sort_by(|a, b| a.total_cmp(b));
            let fallback_depth = 5.0 * nn[(n - 1) / 2].max(1e-9);
            let cos45 = std::f64::consts::FRAC_1_SQRT_2;
            for c in views.iter_mut().filter(|v| needs_depth(v.id)) {
                let mut d: Vec<f64> = pts
                    .iter()
                    .filter_map(|p| {
                        let v = p - c.center;
                        let z = v.dot(&c.axis);
                        (z > 0.0 && z >= cos45 * v.norm()).then_some(z)
                    })
                    .collect();
                c.depth = if d.is_empty() {
                    fallback_depth
                } else {
                    d.sort_by(|a, b| a.total_cmp(b));
                    d[(d.len() - 1) / 2]
                };
            }
        }
        if let Some(depths) = view_depths {
            for c in views.iter_mut() {
                if let Some(&d) = depths.get(&c.id).filter(|d| d.is_finite() && **d > 0.0) {
                    c.depth = d;
                }
            }
        }
        let index: HashMap<ImageId, usize> = views.iter().enumerate().map(|(k, c)| (c.id, k)).collect();
        let has_tracks = gt.points3d.values().any(|p| p.track.len() >= 2);
        let covisibility = has_tracks.then(|| {
            let mut count: Vec<HashMap<usize, usize>> = vec![HashMap::new(); n];
            let mut obs = vec![0usize; n];
            for p in gt.points3d.values() {
                let mut ims: Vec<usize> = p.track.iter().filter_map(|t| index.get(&t.image_id).copied()).collect();
                ims.sort_unstable();
                ims.dedup();
                for &a in &ims {
                    obs[a] += 1;
                    for &b in &ims {
                        if a != b {
                            *count[a].entry(b).or_insert(0) += 1;
                        }
                    }
                }
            }
            (0..n)
                .map(|a| {
                    count[a].iter().map(|(&b, &shared)| (b, shared as f64 / obs[a].min(obs[b]).max(1) as f64)).collect()
                })
                .collect()
        });
        Ok(Self { views, index, covisibility })
    }

    /// Position of an image in [`Self::views`].
    pub fn position(&self, id: ImageId) -> Option<usize> {
        self.index.get(&id).copied()
    }

    /// The point `a_i = c_i + D_i z_i` camera `a` looks at.
    pub fn look_at_point(&self, a: usize) -> Vector3<f64> {
        let c = &self.views[a];
        c.center + c.axis * c.depth
    }

    /// Overlap `o_ab` of views `a` and `b` (positions, `a ≠ b`; see the module docs).
    pub fn overlap(&self, a: usize, b: usize) -> f64 {
        if let Some(cov) = &self.covisibility {
            return cov[a].get(&b).copied().unwrap_or(0.0);
        }
        let (ca, cb) = (&self.views[a], &self.views[b]);
        let cos = ca.axis.dot(&cb.axis);
        if cos <= 0.0 {
            return 0.0;
        }
        let r = 0.5 * (ca.depth + cb.depth) * ca.half_width;
        cos * (1.0 - (self.look_at_point(a) - self.look_at_point(b)).norm() / r).max(0.0)
    }

    /// Triangulation angle (degrees) of the edge `a → b`: the angle at `a_a` between `c_a` and `c_b`.
    pub fn triangulation_angle_deg(&self, a: usize, b: usize) -> f64 {
        let look = self.look_at_point(a);
        let (u, v) = (self.views[a].center - look, self.views[b].center - look);
        (u.dot(&v) / (u.norm() * v.norm()).max(1e-300)).clamp(-1.0, 1.0).acos().to_degrees()
    }

    /// Per view (positions), its up to `max_neighbors` neighbours of highest overlap
    /// `> min_overlap`, as `(position, overlap)` sorted by position.
    pub fn neighbors(&self, max_neighbors: usize, min_overlap: f64) -> Vec<Vec<(usize, f64)>> {
        let n = self.views.len();
        (0..n)
            .map(|a| {
                let mut list: Vec<(usize, f64)> = match &self.covisibility {
                    Some(cov) => cov[a].iter().map(|(&b, &o)| (b, o)).collect(),
                    None => (0..n).filter(|&b| b != a).map(|b| (b, self.overlap(a, b))).filter(|x| x.1 > 0.0).collect(),
                };
                list.retain(|x| x.1 > min_overlap);
                list.sort_by(|x, y| y.1.total_cmp(&x.1).then(x.0.cmp(&y.0)));
                list.truncate(max_neighbors);
                list.sort_by_key(|x| x.0);
                list
            })
            .collect()
    }
}

/// Builds a star set from the registered images of `gt` (see the module docs).
pub fn simulate_stars(gt: &Reconstruction, options: &StarSimulationOptions) -> Result<SimulatedStars, EstimatorError> {
    let (lo, hi) = options.scale_range;
    if !(lo > 0.0 && hi >= lo && hi.is_finite()) {
        return Err(EstimatorError::InvalidInput(format!("scale range [{lo}, {hi}] must satisfy 0 < lo ≤ hi")));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let geometry = ViewGeometry::new(gt, None)?;
    let cams = &geometry.views;
    let n = cams.len();
    let neighbors = geometry.neighbors(options.max_neighbors, options.min_overlap);
    let noise = PoseNoise {
        rotation_noise_deg: options.rotation_noise_deg,
        direction_noise_deg: options.direction_noise_deg,
        baseline_noise_rel: options.baseline_noise_rel,
        focal_noise_rel: options.focal_noise_rel,
    };

    // Stars.
    let centres: Vec<usize> = (0..n).filter(|&a| !neighbors[a].is_empty()).collect();
    let m = centres.len();
    let scales: Vec<f64> = (0..m).map(|_| (lo.ln() + rng.random::<f64>() * (hi / lo).ln()).exp()).collect();
    let mut outlier = vec![false; m];
    let num_outliers = if options.outlier_star_fraction > 0.0 {
        let k = (options.outlier_star_fraction * m as f64).round() as usize;
        if m >= 10 {
            k.max(1)
        } else {
            k
        }
    } else {
        0
    };
    let mut order: Vec<usize> = (0..m).collect();
    shuffle(&mut order, &mut rng);
    for &l in order.iter().take(num_outliers.min(m)) {
        outlier[l] = true;
    }
    let mut swap = vec![false; m];
    let num_swapped = (options.swapped_member_fraction * m as f64).round() as usize;
    shuffle(&mut order, &mut rng);
    for &l in order.iter().filter(|&&l| neighbors[centres[l]].len() >= 2).take(num_swapped) {
        swap[l] = true;
    }

    let mut set = StarSet::default();
    for c in gt.cameras.values() {
        set.cameras.insert(c.camera_id, c.clone());
    }
    for c in cams {
        let im = &gt.images[&c.id];
        set.images.insert(c.id, StarImage { image_id: c.id, name: im.name.clone(), camera_id: im.camera_id });
    }
    let mut swapped = Vec::new();
    let mut outlier_stars = Vec::new();
    for (l, &a) in centres.iter().enumerate() {
        let ca = &cams[a];
        let sample = |rng: &mut ChaCha8Rng, c: &ViewInfo| {
            let f = perturb_focal(rng, c.focal, &noise);
            Some(IntrinsicsSample { fx: f, fy: f, principal_point: Some(c.principal_point) })
        };
        let mut views = vec![StarView {
            image_id: ca.id,
            cam_from_star: Rigid3::identity(),
            overlap: 1.0,
            intrinsics: sample(&mut rng, ca),
            triangulation_angle_deg: None,
        }];
        let mut poses: Vec<(UnitQuaternion<f64>, Vector3<f64>)> = Vec::new();
        for &(b, o) in &neighbors[a] {
            let cb = &cams[b];
            let rel = cb.pose.rotation * ca.pose.rotation.inverse();
            let p = (ca.pose.rotation * (cb.center - ca.center)) * scales[l];
            let pose = if outlier[l] {
                outlier_member_pose(&mut rng, &p)
            } else {
                perturb_member_pose(&mut rng, rel, p, &noise)
            };
            poses.push(pose);
            views.push(StarView {
                image_id: cb.id,
                cam_from_star: Rigid3::identity(),
                overlap: o.min(1.0),
                intrinsics: sample(&mut rng, cb),
                triangulation_angle_deg: Some(geometry.triangulation_angle_deg(a, b)),
            });
        }
        if swap[l] {
            let k = poses.len();
            let x = rng.random_range(0..k);
            let mut y = rng.random_range(0..k - 1);
            if y >= x {
                y += 1;
            }
            poses.swap(x, y);
            swapped.push((l, views[x + 1].image_id, views[y + 1].image_id));
        }
        for (k, (rel, p)) in poses.into_iter().enumerate() {
            views[k + 1].cam_from_star = Rigid3::new(rel, -(rel * p));
        }
        if outlier[l] {
            outlier_stars.push(l);
        }
        set.stars.push(LocalStar { views, points: Vec::new() });
    }
    Ok(SimulatedStars { stars: set, scales, outlier_stars, swapped })
}

fn shuffle(v: &mut [usize], rng: &mut ChaCha8Rng) {
    for i in (1..v.len()).rev() {
        let j = rng.random_range(0..=i);
        v.swap(i, j);
    }
}

/// `cam_from_world` of a camera at `center` looking at `target`, image y axis towards `−up`.
pub fn look_at(center: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Rigid3 {
    let z = (target - center).normalize();
    let mut x = (-up).cross(&z);
    if x.norm() < 1e-9 {
        x = Vector3::x().cross(&z);
        if x.norm() < 1e-9 {
            x = Vector3::y().cross(&z);
        }
    }
    let x = x.normalize();
    let y = z.cross(&x);
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Rigid3::new(rot, -(rot * center))
}

fn scene_with(poses: Vec<Rigid3>, points: Vec<Vector3<f64>>) -> Reconstruction {
    let mut rec = Reconstruction::new();
    rec.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 800.0, 1024, 768));
    for (k, pose) in poses.into_iter().enumerate() {
        let id = k as ImageId + 1;
        let image =
            Image { image_id: id, name: format!("img_{id:05}.jpg"), camera_id: 1, frame_id: 0, points2d: Vec::new() };
        rec.add_image_with_trivial_frame(image, Some(pose));
    }
    for (k, p) in points.into_iter().enumerate() {
        rec.points3d.insert(k as u64 + 1, Point3D { xyz: p, color: [128, 128, 128], error: -1.0, track: Vec::new() });
    }
    rec
}

/// `n` cameras on a ring of radius 10 around the origin (radius and height jittered ±0.5,
/// look-at point jittered by 0.5), looking inward at a cloud of 500 points within radius 3.
/// One SIMPLE_PINHOLE camera, f = 800, 1024 × 768. Points have no tracks.
pub fn ring_scene(n: usize, seed: u64) -> Reconstruction {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let poses = (0..n)
        .map(|k| {
            let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            let r = 10.0 + (rng.random::<f64>() - 0.5);
            let c = Vector3::new(r * a.cos(), r * a.sin(), rng.random::<f64>() - 0.5);
            let t = Vector3::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5) * 0.5;
            look_at(&c, &t, &Vector3::z())
        })
        .collect();
    let points = (0..500).map(|_| random_unit(&mut rng) * 3.0 * rng.random::<f64>()).collect();
    scene_with(poses, points)
}

/// About `n` cameras on a square grid (spacing 1) at height 10 ± 0.5, looking down at the
/// ground plane with a random tilt up to 15° and random heading; 2 000 ground points.
pub fn grid_scene(n: usize, seed: u64) -> Reconstruction {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let side = (n as f64).sqrt().ceil() as usize;
    let poses = (0..n)
        .map(|k| {
            let c = Vector3::new((k % side) as f64, (k / side) as f64, 10.0 + rng.random::<f64>() - 0.5);
            let tilt = rng.random::<f64>() * 15f64.to_radians();
            let dir = rng.random::<f64>() * 2.0 * std::f64::consts::PI;
            let target = Vector3::new(c.x + 10.0 * tilt.tan() * dir.cos(), c.y + 10.0 * tilt.tan() * dir.sin(), 0.0);
            let heading = rng.random::<f64>() * 2.0 * std::f64::consts::PI;
            look_at(&c, &target, &Vector3::new(heading.cos(), heading.sin(), 0.0))
        })
        .collect();
    let points = (0..2000)
        .map(|_| {
            Vector3::new(
                rng.random::<f64>() * side as f64,
                rng.random::<f64>() * side as f64,
                0.3 * rng.random::<f64>(),
            )
        })
        .collect();
    scene_with(poses, points)
}

/// The true `s_l` per star index, as a map (for tests comparing recovered scales).
pub fn scales_by_star(sim: &SimulatedStars) -> BTreeMap<usize, f64> {
    sim.scales.iter().copied().enumerate().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_the_axis() {
        let c = Vector3::new(1.0, 2.0, 3.0);
        let t = Vector3::new(-2.0, 0.5, 0.0);
        let p = look_at(&c, &t, &Vector3::z());
        let in_cam = p.transform_point(&t);
        assert!(in_cam.x.abs() < 1e-12 && in_cam.y.abs() < 1e-12 && in_cam.z > 0.0);
        assert!((p.center() - c).norm() < 1e-12);
        // World up appears towards −y in the image.
        let up = p.rotation * Vector3::z();
        assert!(up.y < 0.0);
    }

    #[test]
    fn clean_stars_match_ground_truth_and_are_seeded() {
        let gt = ring_scene(40, 7);
        let opts = StarSimulationOptions { max_neighbors: 6, seed: 3, ..Default::default() };
        let sim = simulate_stars(&gt, &opts).unwrap();
        sim.stars.validate().unwrap();
        assert_eq!(sim.stars.stars.len(), 40);
        assert_eq!(sim, simulate_stars(&gt, &opts).unwrap());
        for (l, star) in sim.stars.stars.iter().enumerate() {
            assert_eq!(star.views.len(), 7);
            let ci = gt.cam_from_world(star.views[0].image_id).unwrap();
            for k in 1..star.views.len() {
                let cj = gt.cam_from_world(star.views[k].image_id).unwrap();
                let want = cj * ci.inverse();
                let got = star.member_from_center(k);
                assert!(got.rotation.angle_to(&want.rotation) < 1e-12);
                assert!((got.translation - want.translation * sim.scales[l]).norm() < 1e-9 * sim.scales[l]);
                assert!(star.views[k].triangulation_angle_deg.unwrap() > 0.5);
            }
        }
        let s = &sim.scales;
        assert!(s.iter().all(|&x| (0.1..=10.0).contains(&x)));
    }

    #[test]
    fn outliers_and_swaps_are_applied() {
        let gt = ring_scene(50, 1);
        let opts =
            StarSimulationOptions { outlier_star_fraction: 0.1, swapped_member_fraction: 0.1, ..Default::default() };
        let sim = simulate_stars(&gt, &opts).unwrap();
        assert_eq!(sim.outlier_stars.len(), 5);
        assert_eq!(sim.swapped.len(), 5);
        let l = sim.outlier_stars[0];
        let star = &sim.stars.stars[l];
        let ci = gt.cam_from_world(star.views[0].image_id).unwrap();
        let cj = gt.cam_from_world(star.views[1].image_id).unwrap();
        assert!(star.member_from_center(1).rotation.angle_to(&(cj * ci.inverse()).rotation) > 1e-3);
    }
}
