//! The simulated feedforward backend: [`SyntheticBackend`] implements the pipeline's
//! `LocalReconstructor` slot (paper §3.2, eq. 3: `FF(S_l) → poses, depth, focal lengths`) by
//! perturbing exact ground truth the way a feedforward backbone errs.
//!
//! For a star `S_l` with centre `i` and members `j` (GT poses `T = cam_from_world`, centres `c`):
//!
//! * **Scale**: one unknown `s_l`, log-uniform in `scale_range`; member `j` sits at
//!   `p_j = s_l R_i (c_j − c_i)` in the centre's camera frame with `R_ij = R_j R_iᵀ`, i.e.
//!   `cam_from_star = (R_ij, −R_ij p_j)`, and every depth is `s_l · z` (star units).
//! * **Difficulty**: every pose σ of the star is multiplied by `k_l = exp(spread · N(0, 1))`.
//! * **Pose and focal noise**: `gluemap_core::estimators::star_simulation::perturb_member_pose`
//!   and `perturb_focal` (one noise model shared with `simulate_stars`).
//! * **Outlier star** (probability `outlier_star_fraction`): every member gets a uniformly random
//!   rotation and direction (`outlier_member_pose`).
//! * **Doppelganger confusion** (probability `doppelganger_fraction` per member, when the scene
//!   has symmetries): the member's GT pose is replaced by its symmetric twin's,
//!   `T'_j = T_j ∘ S⁻¹` for a symmetry `S` (world → world) drawn uniformly — the camera at
//!   `S(c_j)` that sees `S(X)` where `j` sees `X`, hence the same image — before the noise.
//! * **Depth** on a grid whose longer side is `depth_max_side` (module [`crate::depth`]).
//! * **Overlap** weights from the GT overlap model (`star_simulation::ViewGeometry`).
//!
//! Determinism: star `l` draws from `ChaCha8(hash(seed, centre id))` and each member's depth from
//! `ChaCha8(hash(star seed, member id))`, so the output depends only on the seed and the star,
//! never on call order or thread.

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

use gluemap_core::estimators::intrinsics_averaging::IntrinsicsSample;
use gluemap_core::estimators::star::{LocalStar, StarImage, StarSet};
use gluemap_core::estimators::star_simulation::{
    gaussian, outlier_member_pose, perturb_focal, perturb_member_pose, ViewGeometry,
};
use gluemap_core::pipeline::stages::{DepthMap, LocalReconstructor, StageError, Star, StarMember, StarReconstruction};
use gluemap_core::scene::{ImageId, Rigid3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::depth::{depth_grid_size, simulate_depth};
use crate::options::SyntheticBackendOptions;
use crate::source::GroundTruthSource;
use crate::SyntheticError;

/// SplitMix64's finaliser: a bijective 64-bit mix (Steele, Lea & Flood 2014).
fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of the star centred on `centre`.
pub fn star_seed(seed: u64, centre: ImageId) -> u64 {
    mix64(seed ^ mix64(centre as u64 ^ 0x5354_4152)) // "STAR"
}

fn member_seed(star_seed: u64, member: ImageId) -> u64 {
    mix64(star_seed ^ mix64(member as u64 ^ 0x4445_5054)) // "DEPT"
}

/// One simulated star with what was done to it (for tests and benchmarks).
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedStar {
    pub reconstruction: StarReconstruction,
    /// The star's true scale `s_l` (star units = `s_l` × GT units).
    pub scale: f64,
    /// The difficulty factor `k_l` of its pose noise.
    pub difficulty: f64,
    pub outlier: bool,
    /// `(member, symmetry index)` of the members placed at their symmetric twin's pose.
    pub doppelgangers: Vec<(ImageId, usize)>,
    /// Depth pixels changed by edge artefacts, over all members.
    pub depth_artefacts: usize,
}

/// The simulated feedforward backend (see the module docs).
pub struct SyntheticBackend {
    source: Arc<dyn GroundTruthSource>,
    options: SyntheticBackendOptions,
    geometry: ViewGeometry,
}

impl std::fmt::Debug for SyntheticBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SyntheticBackend")
            .field("source", &self.source.describe())
            .field("options", &self.options)
            .finish()
    }
}

/// Grid of the per-image depth hint (median GT depth) the overlap model uses.
const HINT_GRID: (u32, u32) = (16, 12);

impl SyntheticBackend {
    /// A backend over `source`. The overlap model takes each image's median GT depth (on a
    /// 16 × 12 grid) as its viewing depth.
    pub fn new(source: Arc<dyn GroundTruthSource>, options: SyntheticBackendOptions) -> Result<Self, SyntheticError> {
        options.noise.validate()?;
        let gt = source.reconstruction();
        let ids = gt.registered_image_ids();
        let hints: Vec<(ImageId, Option<f64>)> = ids
            .par_iter()
            .map(|&id| {
                let d = source.depth(id, HINT_GRID.0, HINT_GRID.1)?;
                let mut pos: Vec<f32> = d.into_iter().filter(|v| *v > 0.0).collect();
                if pos.is_empty() {
                    return Ok((id, None));
                }
                let k = pos.len() / 2;
                Ok((id, Some(*pos.select_nth_unstable_by(k, f32::total_cmp).1 as f64)))
            })
            .collect::<Result<_, SyntheticError>>()?;
        let hints: HashMap<ImageId, f64> = hints.into_iter().filter_map(|(id, d)| d.map(|d| (id, d))).collect();
        let geometry = ViewGeometry::new(gt, Some(&hints))
            .map_err(|e| SyntheticError::BadOption(format!("{}: {e}", source.describe())))?;
        Ok(Self { source, options, geometry })
    }

    pub fn options(&self) -> &SyntheticBackendOptions {
        &self.options
    }

    pub fn source(&self) -> &dyn GroundTruthSource {
        self.source.as_ref()
    }

    pub fn geometry(&self) -> &ViewGeometry {
        &self.geometry
    }

    /// Stars from GT overlap: every registered image with its up to `max_neighbors` neighbours
    /// of highest overlap `> min_overlap` (paper §3.2: 25), centre first; images without a
    /// neighbour are no centre.
    pub fn stars(&self, max_neighbors: usize, min_overlap: f64) -> Vec<Star> {
        let views = &self.geometry.views;
        self.geometry
            .neighbors(max_neighbors, min_overlap)
            .into_iter()
            .enumerate()
            .filter(|(_, n)| !n.is_empty())
            .map(|(a, n)| Star {
                members: std::iter::once(views[a].id).chain(n.into_iter().map(|(b, _)| views[b].id)).collect(),
            })
            .collect()
    }

    fn bad_star(&self, message: String) -> StageError {
        StageError::BadInput { path: self.source.path(), message }
    }

    /// Simulates one star with the configured depth.
    pub fn simulate(&self, star: &Star) -> Result<SimulatedStar, StageError> {
        self.simulate_with(star, true)
    }

    /// Simulates one star; `with_depth = false` skips the depth maps (large graphs: depth can be
    /// made later, on demand, by [`Self::member_depth`]).
    pub fn simulate_with(&self, star: &Star, with_depth: bool) -> Result<SimulatedStar, StageError> {
        let gt = self.source.reconstruction();
        if star.members.is_empty() {
            return Err(self.bad_star("empty star".into()));
        }
        let mut seen = BTreeSet::new();
        let mut positions = Vec::with_capacity(star.members.len());
        for &id in &star.members {
            if !seen.insert(id) {
                return Err(self.bad_star(format!("image {id} appears twice in the star of image {}", star.members[0])));
            }
            let pos = self.geometry.position(id).ok_or_else(|| {
                self.bad_star(format!("image {id} of the star of image {} is not a registered GT image", star.members[0]))
            })?;
            positions.push(pos);
        }
        let noise = &self.options.noise;
        let seed = star_seed(self.options.seed, star.members[0]);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (lo, hi) = noise.scale_range;
        let scale = (lo.ln() + rng.random::<f64>() * (hi / lo).ln()).exp();
        let difficulty = (noise.difficulty_spread * gaussian(&mut rng)).exp();
        let outlier = rng.random::<f64>() < noise.outlier_star_fraction;
        let pose_noise = noise.pose.scaled(difficulty);
        let symmetries = self.source.symmetries();

        let views = &self.geometry.views;
        let centre = &views[positions[0]];
        let mut members = Vec::with_capacity(star.members.len());
        let mut doppelgangers = Vec::new();
        for (k, &pos) in positions.iter().enumerate() {
            let v = &views[pos];
            let image = &gt.images[&v.id];
            let cam_from_star = if k == 0 {
                Rigid3::identity()
            } else {
                let confused = rng.random::<f64>() < noise.doppelganger_fraction && !symmetries.is_empty();
                let pose = if confused {
                    let s = rng.random_range(0..symmetries.len());
                    doppelgangers.push((v.id, s));
                    v.pose * symmetries[s].inverse()
                } else {
                    v.pose
                };
                let rel = pose.rotation * centre.pose.rotation.inverse();
                let p = (centre.pose.rotation * (pose.center() - centre.center)) * scale;
                let (rel, p) = if outlier {
                    outlier_member_pose(&mut rng, &p)
                } else {
                    perturb_member_pose(&mut rng, rel, p, &pose_noise)
                };
                Rigid3::new(rel, -(rel * p))
            };
            let focal_length = perturb_focal(&mut rng, v.focal, &pose_noise);
            let overlap = if k == 0 { 1.0 } else { self.geometry.overlap(positions[0], pos).clamp(0.0, 1.0) };
            members.push(StarMember {
                image_id: v.id,
                camera_id: image.camera_id,
                cam_from_star,
                focal_length,
                overlap,
                triangulation_angle_deg: None,
                depth: None,
            });
        }

        let mut depth_artefacts = 0;
        if with_depth && self.options.depth_max_side > 0 {
            let maps: Vec<(DepthMap, usize)> = star
                .members
                .par_iter()
                .map(|&id| self.member_depth_seeded(seed, id, scale))
                .collect::<Result<_, StageError>>()?;
            for (m, (map, artefacts)) in members.iter_mut().zip(maps) {
                m.depth = Some(map);
                depth_artefacts += artefacts;
            }
        }
        Ok(SimulatedStar {
            reconstruction: StarReconstruction { star: star.clone(), members },
            scale,
            difficulty,
            outlier,
            doppelgangers,
            depth_artefacts,
        })
    }

    /// The depth map of `member` as simulated in `star` (the same as [`Self::simulate`] gives),
    /// computed alone: for large graphs, where keeping every star's depth is too much memory.
    pub fn member_depth(&self, star: &Star, member: ImageId) -> Result<DepthMap, StageError> {
        if !star.members.contains(&member) {
            return Err(self.bad_star(format!("image {member} is not in the star of image {}", star.members[0])));
        }
        let sim = self.simulate_with(star, false)?;
        Ok(self.member_depth_seeded(star_seed(self.options.seed, star.members[0]), member, sim.scale)?.0)
    }

    fn member_depth_seeded(&self, star_seed: u64, id: ImageId, scale: f64) -> Result<(DepthMap, usize), StageError> {
        let gt = self.source.reconstruction();
        let image = &gt.images[&id];
        let cam = gt.cameras.get(&image.camera_id).ok_or_else(|| self.bad_star(format!("image {id} has no camera")))?;
        let (w, h) = depth_grid_size(cam.width, cam.height, self.options.depth_max_side);
        let z = self.source.depth(id, w, h).map_err(|e| self.bad_star(e.to_string()))?;
        let mut rng = ChaCha8Rng::seed_from_u64(member_seed(star_seed, id));
        let sim = simulate_depth(&z, w, h, scale, &self.options.noise, &mut rng);
        Ok((DepthMap { width: w, height: h, depth: sim.depth, confidence: sim.confidence }, sim.artefacts))
    }

    /// The stars as the global merge reads them: cameras and images from the GT model,
    /// member focal estimates as intrinsics samples (GT principal point), and triangulation
    /// angles from the GT overlap model.
    pub fn to_star_set(&self, stars: &[SimulatedStar]) -> StarSet {
        let gt = self.source.reconstruction();
        let mut set = StarSet::default();
        for c in gt.cameras.values() {
            set.cameras.insert(c.camera_id, c.clone());
        }
        for v in &self.geometry.views {
            let im = &gt.images[&v.id];
            set.images.insert(v.id, StarImage { image_id: v.id, name: im.name.clone(), camera_id: im.camera_id });
        }
        for s in stars {
            let mut local = LocalStar::from_reconstruction(&s.reconstruction);
            let a = self.geometry.position(local.views[0].image_id);
            for view in local.views.iter_mut() {
                let b = self.geometry.position(view.image_id);
                if let Some(i) = view.intrinsics.as_mut() {
                    i.principal_point = b.map(|b| self.geometry.views[b].principal_point);
                } else if let Some(b) = b {
                    let f = self.geometry.views[b].focal;
                    view.intrinsics = Some(IntrinsicsSample {
                        fx: f,
                        fy: f,
                        principal_point: Some(self.geometry.views[b].principal_point),
                    });
                }
                if let (Some(a), Some(b)) = (a, b) {
                    if a != b {
                        view.triangulation_angle_deg = Some(self.geometry.triangulation_angle_deg(a, b));
                    }
                }
            }
            set.stars.push(local);
        }
        set
    }
}

impl LocalReconstructor for SyntheticBackend {
    fn name(&self) -> &str {
        "synthetic"
    }

    fn reconstruct(&self, star: &Star) -> Result<StarReconstruction, StageError> {
        self.simulate(star).map(|s| s.reconstruction)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::options::{NoiseModel, Preset};
    use gluemap_core::estimators::star_simulation::ring_scene;
    use gluemap_core::scene::Reconstruction;
    use nalgebra::{UnitQuaternion, Vector2, Vector3};
    use std::path::PathBuf;

    /// A sphere of radius 3 at the origin seen by `ring_scene`'s cameras (1024 × 768, f = 800):
    /// analytic depth, and (optionally) a 90° turn about z as a symmetry.
    pub(crate) struct SphereSource {
        pub gt: Reconstruction,
        pub symmetries: Vec<Rigid3>,
    }

    impl SphereSource {
        pub(crate) fn new(n: usize, symmetric: bool) -> Self {
            let turn = Rigid3::new(
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
                Vector3::zeros(),
            );
            Self { gt: ring_scene(n, 11), symmetries: if symmetric { vec![turn] } else { Vec::new() } }
        }
    }

    impl GroundTruthSource for SphereSource {
        fn reconstruction(&self) -> &Reconstruction {
            &self.gt
        }
        fn symmetries(&self) -> &[Rigid3] {
            &self.symmetries
        }
        fn depth(&self, image_id: ImageId, width: u32, height: u32) -> Result<Vec<f32>, SyntheticError> {
            let pose =
                self.gt.cam_from_world(image_id).ok_or(SyntheticError::BadOption(format!("no image {image_id}")))?;
            let cam = &self.gt.cameras[&self.gt.images[&image_id].camera_id];
            let (sx, sy) = (cam.width as f64 / width as f64, cam.height as f64 / height as f64);
            let c = pose.center();
            let r_wc = pose.rotation.inverse();
            let mut out = vec![0f32; (width * height) as usize];
            for r in 0..height as usize {
                for col in 0..width as usize {
                    let n = cam.cam_from_img(&Vector2::new((col as f64 + 0.5) * sx, (r as f64 + 0.5) * sy)).unwrap();
                    let d = r_wc * Vector3::new(n.x, n.y, 1.0);
                    // |c + t d|² = 9.
                    let (a, b, cc) = (d.dot(&d), 2.0 * c.dot(&d), c.dot(&c) - 9.0);
                    let disc = b * b - 4.0 * a * cc;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / (2.0 * a);
                        if t > 0.0 {
                            out[r * width as usize + col] = t as f32;
                        }
                    }
                }
            }
            Ok(out)
        }
        fn describe(&self) -> String {
            "test sphere".into()
        }
        fn path(&self) -> PathBuf {
            PathBuf::from("<test sphere>")
        }
    }

    fn backend(
        preset: Preset,
        symmetric: bool,
        depth_max_side: u32,
        edit: impl FnOnce(&mut NoiseModel),
    ) -> SyntheticBackend {
        let mut o = SyntheticBackendOptions::from_preset(preset, 5);
        o.depth_max_side = depth_max_side;
        edit(&mut o.noise);
        SyntheticBackend::new(Arc::new(SphereSource::new(24, symmetric)), o).unwrap()
    }

    #[test]
    fn exact_preset_reproduces_ground_truth_up_to_the_star_scale() {
        let b = backend(Preset::Exact, false, 64, |_| {});
        let gt = &b.source().reconstruction().clone();
        let stars = b.stars(6, 0.05);
        assert_eq!(stars.len(), 24);
        for star in &stars {
            let sim = b.simulate(star).unwrap();
            assert!((0.1..=10.0).contains(&sim.scale));
            let ci = gt.cam_from_world(star.members[0]).unwrap();
            for m in &sim.reconstruction.members {
                let cj = gt.cam_from_world(m.image_id).unwrap();
                let want = cj * ci.inverse();
                assert!(m.cam_from_star.rotation.angle_to(&want.rotation) < 1e-12);
                assert!((m.cam_from_star.translation - want.translation * sim.scale).norm() < 1e-9 * sim.scale);
                assert_eq!(m.focal_length, 800.0);
                let d = m.depth.as_ref().unwrap();
                assert_eq!((d.width, d.height), (64, 48));
                let z = b.source().depth(m.image_id, 64, 48).unwrap();
                for (got, z) in d.depth.iter().zip(&z) {
                    assert_eq!(*got, (sim.scale * *z as f64) as f32);
                }
                assert!(m.overlap > 0.0 && m.overlap <= 1.0);
            }
        }
    }

    #[test]
    fn seeded_per_star_regardless_of_order_and_thread() {
        let b = backend(Preset::Pi3Like, true, 32, |_| {});
        let stars = b.stars(5, 0.05);
        let forward: Vec<SimulatedStar> = stars.iter().map(|s| b.simulate(s).unwrap()).collect();
        let backward: Vec<SimulatedStar> = stars.iter().rev().map(|s| b.simulate(s).unwrap()).collect();
        let parallel: Vec<SimulatedStar> = stars.par_iter().map(|s| b.simulate(s).unwrap()).collect();
        for (k, f) in forward.iter().enumerate() {
            assert_eq!(f, &backward[stars.len() - 1 - k]);
            assert_eq!(f, &parallel[k]);
        }
        let m = stars[3].members[2];
        assert_eq!(
            &b.member_depth(&stars[3], m).unwrap(),
            forward[3].reconstruction.members[2].depth.as_ref().unwrap()
        );
        // Another seed, another output.
        let mut o = *b.options();
        o.seed += 1;
        let other = SyntheticBackend::new(Arc::new(SphereSource::new(24, true)), o).unwrap();
        assert_ne!(other.simulate(&stars[0]).unwrap(), forward[0]);
    }

    #[test]
    fn rotation_noise_matches_the_configured_sigma() {
        // Without difficulty spread or outliers the rotation-noise angle is |N(0, σ²)|: median 0.6745 σ.
        let b = backend(Preset::Pi3Like, false, 0, |n| {
            n.difficulty_spread = 0.0;
            n.outlier_star_fraction = 0.0;
        });
        let sigma = b.options().noise.pose.rotation_noise_deg;
        let gt = b.source().reconstruction().clone();
        let mut rot = Vec::new();
        let mut focal = Vec::new();
        for seed in 0..20 {
            let mut o = *b.options();
            o.seed = seed;
            let bs = SyntheticBackend::new(Arc::new(SphereSource::new(24, false)), o).unwrap();
            for star in bs.stars(8, 0.05) {
                let sim = bs.simulate(&star).unwrap();
                rot.extend(crate::metrics::star_pose_errors(&gt, &sim.reconstruction).edge_rotation_deg);
                focal.extend(sim.reconstruction.members.iter().map(|m| m.focal_length / 800.0 - 1.0));
            }
        }
        rot.sort_by(f64::total_cmp);
        let median = rot[rot.len() / 2];
        assert!((median / (0.6745 * sigma) - 1.0).abs() < 0.1, "median {median} vs σ {sigma} over {}", rot.len());
        let sd = (focal.iter().map(|f| f * f).sum::<f64>() / focal.len() as f64).sqrt();
        assert!((sd / b.options().noise.pose.focal_noise_rel - 1.0).abs() < 0.1, "focal sd {sd}");
    }

    #[test]
    fn outlier_stars_occur_at_the_configured_rate() {
        let b = backend(Preset::Exact, false, 0, |n| n.outlier_star_fraction = 0.25);
        let mut outliers = 0;
        let mut total = 0;
        let gt = b.source().reconstruction().clone();
        for seed in 0..10 {
            let mut o = *b.options();
            o.seed = seed;
            let bs = SyntheticBackend::new(Arc::new(SphereSource::new(24, false)), o).unwrap();
            for star in bs.stars(4, 0.05) {
                let sim = bs.simulate(&star).unwrap();
                total += 1;
                let worst = crate::metrics::star_pose_errors(&gt, &sim.reconstruction)
                    .edge_rotation_deg
                    .into_iter()
                    .fold(0.0, f64::max);
                assert_eq!(sim.outlier, worst > 1e-6, "outlier flag and pose disagree");
                outliers += sim.outlier as usize;
            }
        }
        let rate = outliers as f64 / total as f64;
        assert!((rate - 0.25).abs() < 0.08, "{rate}");
    }

    #[test]
    fn doppelganger_member_sits_at_its_symmetric_twin() {
        let b = backend(Preset::Exact, true, 0, |n| n.doppelganger_fraction = 1.0);
        let gt = b.source().reconstruction().clone();
        let s = b.source().symmetries()[0];
        let star = &b.stars(5, 0.05)[0];
        let sim = b.simulate(star).unwrap();
        assert_eq!(sim.doppelgangers.len(), star.members.len() - 1);
        let ci = gt.cam_from_world(star.members[0]).unwrap();
        for m in &sim.reconstruction.members[1..] {
            let twin = gt.cam_from_world(m.image_id).unwrap() * s.inverse();
            let want = twin * ci.inverse();
            assert!(m.cam_from_star.rotation.angle_to(&want.rotation) < 1e-12);
            assert!((m.cam_from_star.translation - want.translation * sim.scale).norm() < 1e-9 * sim.scale);
            // …which is far from the member's true pose.
            let truth = gt.cam_from_world(m.image_id).unwrap() * ci.inverse();
            assert!(m.cam_from_star.rotation.angle_to(&truth.rotation) > 1.0);
        }
        // Without symmetries nothing is confused.
        let b = backend(Preset::Exact, false, 0, |n| n.doppelganger_fraction = 1.0);
        assert!(b.simulate(&b.stars(5, 0.05)[0]).unwrap().doppelgangers.is_empty());
    }

    #[test]
    fn exact_depth_is_consistent_with_the_star_poses() {
        // Unproject member i's depth (star units) through its focal, move it with the star
        // poses into member j, and compare with j's depth there (bilinear): exact up to sampling.
        let b = backend(Preset::Exact, false, 128, |_| {});
        let star = &b.stars(4, 0.05)[2];
        let sim = b.simulate(star).unwrap();
        let gt = b.source().reconstruction();
        let cam = &gt.cameras[&1];
        let ms = &sim.reconstruction.members;
        let (mi, mj) = (&ms[0], &ms[1]);
        let (di, dj) = (mi.depth.as_ref().unwrap(), mj.depth.as_ref().unwrap());
        let (w, h) = (di.width as usize, di.height as usize);
        let (sx, sy) = (cam.width as f64 / w as f64, cam.height as f64 / h as f64);
        let j_from_i = mj.cam_from_star * mi.cam_from_star.inverse();
        let mut rel = Vec::new();
        for r in (0..h).step_by(3) {
            for c in (0..w).step_by(3) {
                let z = di.depth[r * w + c] as f64;
                if z <= 0.0 {
                    continue;
                }
                let n = cam.cam_from_img(&Vector2::new((c as f64 + 0.5) * sx, (r as f64 + 0.5) * sy)).unwrap();
                let pj = j_from_i.transform_point(&(Vector3::new(n.x, n.y, 1.0) * z));
                let Some(xy) = cam.img_from_cam(&pj) else { continue };
                let (u, v) = (xy.x / sx - 0.5, xy.y / sy - 0.5);
                if u < 0.0 || v < 0.0 || u >= (w - 1) as f64 || v >= (h - 1) as f64 {
                    continue;
                }
                let (u0, v0) = (u.floor() as usize, v.floor() as usize);
                let q = [
                    dj.depth[v0 * w + u0],
                    dj.depth[v0 * w + u0 + 1],
                    dj.depth[(v0 + 1) * w + u0],
                    dj.depth[(v0 + 1) * w + u0 + 1],
                ];
                if q.iter().any(|d| *d <= 0.0) {
                    continue;
                }
                let (a, bb) = (u - u0 as f64, v - v0 as f64);
                let dz = (1.0 - bb) * ((1.0 - a) * q[0] as f64 + a * q[1] as f64)
                    + bb * ((1.0 - a) * q[2] as f64 + a * q[3] as f64);
                // Visible from j only where j's surface is not in front.
                if (dz - pj.z).abs() < 0.05 * pj.z {
                    rel.push((dz - pj.z).abs() / pj.z);
                }
            }
        }
        assert!(rel.len() > 100, "{} consistent samples", rel.len());
        rel.sort_by(f64::total_cmp);
        assert!(rel[rel.len() / 2] < 1e-3, "median relative depth error {}", rel[rel.len() / 2]);
    }

    #[test]
    fn bad_stars_are_bad_input() {
        let b = backend(Preset::Exact, false, 0, |_| {});
        assert!(matches!(b.reconstruct(&Star { members: vec![] }), Err(StageError::BadInput { .. })));
        let err = b.reconstruct(&Star { members: vec![1, 999] }).unwrap_err();
        assert!(err.to_string().contains("999"), "{err}");
        assert!(b.reconstruct(&Star { members: vec![1, 2, 1] }).unwrap_err().to_string().contains("twice"));
        assert_eq!(b.name(), "synthetic");
    }

    #[test]
    fn star_set_merges_to_the_ground_truth_rotations() {
        let b = backend(Preset::Exact, false, 0, |_| {});
        let sims: Vec<SimulatedStar> = b.stars(6, 0.05).iter().map(|s| b.simulate_with(s, false).unwrap()).collect();
        let set = b.to_star_set(&sims);
        set.validate().unwrap();
        let merged = gluemap_core::estimators::merge_stars(&set, &Default::default()).unwrap();
        let rec = &merged.components[0].reconstruction;
        let gt = b.source().reconstruction();
        let ids = gt.registered_image_ids();
        assert_eq!(rec.registered_image_ids().len(), ids.len());
        // Relative rotations of all pairs agree (the global frame is a gauge).
        let (a0, b0) = (gt.cam_from_world(ids[0]).unwrap(), rec.cam_from_world(ids[0]).unwrap());
        for &id in &ids[1..] {
            let g = gt.cam_from_world(id).unwrap().rotation * a0.rotation.inverse();
            let e = rec.cam_from_world(id).unwrap().rotation * b0.rotation.inverse();
            assert!(g.angle_to(&e).to_degrees() < 1e-6);
        }
    }
}
