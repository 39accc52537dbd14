//! `synthetic` tracker: deep tracks (the `tracker` slot, VGGSfM in the paper §3.4) simulated
//! from exact ground truth — a stand-in for a learned point tracker, for tests and ablations.
//!
//! # Model (per star; everything seeded by `(seed, centre id)`)
//!
//! * **Queries**: `num_queries` pixels drawn uniformly in the centre image where the GT depth
//!   (ray-cast or read on a grid whose longer side is `depth_max_side`) has a surface.
//! * **Propagation**: the query's GT 3D point `X` is projected into every member with the GT
//!   pose and camera. It is **visible** there when it projects inside the image, in front of
//!   the camera, and the member's GT depth at that pixel agrees with `X`'s depth within
//!   `occlusion_rel` (relative): otherwise it is occluded and not observed.
//! * **Noise**: every observation but the query gets `N(0, noise_px²)` per coordinate.
//! * **Dropouts**: each visible observation is lost with probability `dropout`.
//! * **Wrong tracks**: with probability `outlier_fraction` a track's member observations are
//!   replaced by uniformly random pixels of the member (a tracker that latched onto the wrong
//!   thing; visible members keep their count).
//! * A track keeps the query and at least one member observation.
//!
//! What it does not model: tracking drift along a track, confidence scores, and the tracker's
//! bias towards textured regions (queries are uniform over surfaces).

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0)` also rejects NaN

use std::sync::Arc;

use gluemap_core::estimators::star_simulation::gaussian;
use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::pipeline::stages::{StageError, Star, Track2D, Tracker};
use gluemap_core::plugin::{register_builtin, BuiltinFactory, BuiltinPlugin, PluginError};
use gluemap_core::scene::{pixel_center_from_index, ImageId};
use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::backend::star_seed;
use crate::depth::depth_grid_size;
use crate::registration::source_from_toml;
use crate::source::GroundTruthSource;
use crate::SyntheticError;

/// Options of the synthetic tracker (`[local.tracker_options]`).
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerOptions {
    pub num_queries: usize,
    pub noise_px: f64,
    pub dropout: f64,
    pub outlier_fraction: f64,
    pub occlusion_rel: f64,
    pub depth_max_side: u32,
    pub seed: u64,
}

impl TrackerOptions {
    /// Defaults (a good learned tracker: 1 px noise, 10 % dropouts, 5 % wrong tracks).
    pub fn new(seed: u64) -> Self {
        Self {
            num_queries: 256,
            noise_px: 1.0,
            dropout: 0.1,
            outlier_fraction: 0.05,
            occlusion_rel: 0.02,
            depth_max_side: 256,
            seed,
        }
    }

    /// From `[local.tracker_options]`; unknown keys are refused with the known ones.
    pub fn from_toml(t: &toml::Table, default_seed: u64) -> Result<Self, SyntheticError> {
        let mut o = Self::new(default_seed);
        for (key, value) in t {
            let float = || match value {
                toml::Value::Float(f) => Ok(*f),
                toml::Value::Integer(i) => Ok(*i as f64),
                v => Err(SyntheticError::BadOption(format!("[local.tracker_options] {key} = {v}: must be a number"))),
            };
            let uint = || match value {
                toml::Value::Integer(i) if *i >= 0 => Ok(*i as u64),
                v => Err(SyntheticError::BadOption(format!(
                    "[local.tracker_options] {key} = {v}: must be an integer ≥ 0"
                ))),
            };
            match key.as_str() {
                "num_queries" => o.num_queries = uint()? as usize,
                "noise_px" => o.noise_px = float()?,
                "dropout" => o.dropout = float()?,
                "outlier_fraction" => o.outlier_fraction = float()?,
                "occlusion_rel" => o.occlusion_rel = float()?,
                "depth_max_side" => o.depth_max_side = uint()?.clamp(1, 4096) as u32,
                "seed" => o.seed = uint()?,
                k => {
                    return Err(SyntheticError::BadOption(format!(
                        "[local.tracker_options] unknown key '{k}'; known keys: num_queries, noise_px, dropout, outlier_fraction, occlusion_rel, depth_max_side, seed"
                    )))
                }
            }
        }
        let unit = |x: f64| (0.0..=1.0).contains(&x);
        if !(o.noise_px >= 0.0
            && o.noise_px.is_finite()
            && unit(o.dropout)
            && unit(o.outlier_fraction)
            && o.occlusion_rel > 0.0)
        {
            return Err(SyntheticError::BadOption(
                "[local.tracker_options]: noise_px ≥ 0, dropout and outlier_fraction in [0, 1], occlusion_rel > 0"
                    .into(),
            ));
        }
        Ok(o)
    }
}

/// The simulated tracker over a ground-truth source.
pub struct SyntheticTracker {
    source: Arc<dyn GroundTruthSource>,
    options: TrackerOptions,
}

impl SyntheticTracker {
    pub fn new(source: Arc<dyn GroundTruthSource>, options: TrackerOptions) -> Self {
        Self { source, options }
    }

    fn bad(&self, message: String) -> StageError {
        StageError::BadInput { path: self.source.path(), message }
    }

    /// GT depth grid of an image, with its size.
    fn depth_grid(&self, id: ImageId) -> Result<(Vec<f32>, u32, u32), StageError> {
        let gt = self.source.reconstruction();
        let cam = &gt.cameras[&gt.images[&id].camera_id];
        let (w, h) = depth_grid_size(cam.width, cam.height, self.options.depth_max_side);
        let d = self.source.depth(id, w, h).map_err(|e| self.bad(e.to_string()))?;
        Ok((d, w, h))
    }
}

/// The GT depth at image point `xy` (nearest grid pixel), 0 outside.
fn depth_at(grid: &(Vec<f32>, u32, u32), width: u64, height: u64, xy: &Vector2<f64>) -> f64 {
    let (d, w, h) = grid;
    let c = (xy.x * *w as f64 / width as f64).floor();
    let r = (xy.y * *h as f64 / height as f64).floor();
    if c < 0.0 || r < 0.0 || c >= *w as f64 || r >= *h as f64 {
        return 0.0;
    }
    d[r as usize * *w as usize + c as usize] as f64
}

impl Tracker for SyntheticTracker {
    fn name(&self) -> &str {
        "synthetic"
    }

    fn track(&self, star: &Star) -> Result<Vec<Track2D>, StageError> {
        let gt = self.source.reconstruction();
        let Some(centre) = star.center() else { return Err(self.bad("empty star".into())) };
        for id in &star.members {
            if gt.cam_from_world(*id).is_none() {
                return Err(self.bad(format!("image {id} of the star of image {centre} is not a registered GT image")));
            }
        }
        let o = &self.options;
        let mut rng = ChaCha8Rng::seed_from_u64(star_seed(o.seed ^ 0x5452_4143, centre)); // "TRAC"
        let grids: Vec<_> = star.members.iter().map(|&id| self.depth_grid(id)).collect::<Result<_, _>>()?;
        let camera_of = |id: ImageId| &gt.cameras[&gt.images[&id].camera_id];
        let c_cam = camera_of(centre);
        let poses: Vec<_> = star.members.iter().filter_map(|&id| gt.cam_from_world(id)).collect();
        let world_from_c = poses[0].inverse();
        let mut tracks = Vec::with_capacity(o.num_queries);
        let mut tries = 0;
        while tracks.len() < o.num_queries && tries < 20 * o.num_queries.max(1) {
            tries += 1;
            let [x, y] = pixel_center_from_index(
                rng.random_range(0..c_cam.width) as f64,
                rng.random_range(0..c_cam.height) as f64,
            );
            let q = Vector2::new(x, y);
            let d = depth_at(&grids[0], c_cam.width, c_cam.height, &q);
            if !(d > 0.0) {
                continue;
            }
            let Ok(ray) = c_cam.cam_from_img(&q) else { continue };
            let world = world_from_c.transform_point(&(Vector3::new(ray.x, ray.y, 1.0) * d));
            let wrong = rng.random::<f64>() < o.outlier_fraction;
            let mut observations = vec![(centre, q)];
            for (k, &id) in star.members.iter().enumerate().skip(1) {
                let cam = camera_of(id);
                let p = poses[k].transform_point(&world);
                let Some(xy) = cam.img_from_cam(&p) else { continue };
                let inside = xy.x >= 0.0 && xy.y >= 0.0 && xy.x < cam.width as f64 && xy.y < cam.height as f64;
                if !inside {
                    continue;
                }
                let seen = depth_at(&grids[k], cam.width, cam.height, &xy);
                if !(seen > 0.0 && (seen - p.z).abs() <= o.occlusion_rel * p.z) {
                    continue;
                }
                if rng.random::<f64>() < o.dropout {
                    continue;
                }
                let xy = if wrong {
                    Vector2::new(rng.random::<f64>() * cam.width as f64, rng.random::<f64>() * cam.height as f64)
                } else {
                    xy + Vector2::new(o.noise_px * gaussian(&mut rng), o.noise_px * gaussian(&mut rng))
                };
                observations.push((id, xy));
            }
            if observations.len() >= 2 {
                tracks.push(Track2D { observations });
            }
        }
        Ok(tracks)
    }
}

fn create(cfg: &PipelineConfig) -> Result<Box<dyn Tracker>, PluginError> {
    let refuse = |e: SyntheticError| PluginError::Create { name: "synthetic".into(), message: e.to_string() };
    let options = TrackerOptions::from_toml(&cfg.local.tracker_options, cfg.run.seed).map_err(refuse)?;
    let source = source_from_toml(&cfg.local.options, &cfg.base_dir).map_err(refuse)?;
    Ok(Box::new(SyntheticTracker::new(source, options)))
}

/// Registers `synthetic` as a built-in tracker (idempotent).
pub fn register_builtin_tracker() {
    register_builtin(BuiltinPlugin {
        name: "synthetic",
        description:
            "simulated point tracker on exact ground truth (stand-in for VGGSfM: noise, dropouts, wrong tracks)",
        factory: BuiltinFactory::Tracker(create),
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::tests::SphereSource;

    fn tracker(options: TrackerOptions) -> (SyntheticTracker, Arc<SphereSource>) {
        let source = Arc::new(SphereSource::new(8, false));
        (SyntheticTracker::new(source.clone(), options), source)
    }

    fn noise_free() -> TrackerOptions {
        TrackerOptions {
            noise_px: 0.0,
            dropout: 0.0,
            outlier_fraction: 0.0,
            num_queries: 60,
            depth_max_side: 128,
            ..TrackerOptions::new(1)
        }
    }

    /// `|x̂_kᵀ E x̂_0|` of an observation against the query, GT poses (normalized coordinates).
    fn epipolar_residual(
        source: &SphereSource,
        (i, xi): (ImageId, Vector2<f64>),
        (j, xj): (ImageId, Vector2<f64>),
    ) -> f64 {
        let gt = &source.gt;
        let rel = gt.cam_from_world(j).unwrap() * gt.cam_from_world(i).unwrap().inverse();
        let cam = |id: ImageId| &gt.cameras[&gt.images[&id].camera_id];
        let a = cam(i).cam_from_img(&xi).unwrap();
        let b = cam(j).cam_from_img(&xj).unwrap();
        let (a, b) = (Vector3::new(a.x, a.y, 1.0), Vector3::new(b.x, b.y, 1.0));
        let t = rel.translation.normalize();
        b.dot(&t.cross(&(rel.rotation * a)))
    }

    #[test]
    fn noise_free_tracks_are_projections_of_one_point() {
        let (t, source) = tracker(noise_free());
        let tracks = t.track(&Star { members: vec![1, 2, 8] }).unwrap();
        assert!(tracks.len() >= 50, "{} tracks", tracks.len());
        for tr in &tracks {
            assert_eq!(tr.observations[0].0, 1, "the query is in the centre");
            for &o in &tr.observations[1..] {
                let r = epipolar_residual(&source, tr.observations[0], o);
                assert!(r.abs() < 1e-6, "epipolar residual {r}");
            }
        }
        // Deterministic.
        assert_eq!(t.track(&Star { members: vec![1, 2, 8] }).unwrap(), tracks);
    }

    #[test]
    fn wrong_tracks_and_dropouts_follow_their_rates() {
        let (t, source) =
            tracker(TrackerOptions { outlier_fraction: 0.3, dropout: 0.2, num_queries: 400, ..noise_free() });
        let tracks = t.track(&Star { members: vec![1, 2] }).unwrap();
        let wrong = tracks
            .iter()
            .filter(|tr| epipolar_residual(&source, tr.observations[0], tr.observations[1]).abs() > 1e-3)
            .count();
        let rate = wrong as f64 / tracks.len() as f64;
        assert!((rate - 0.3).abs() < 0.08, "wrong-track rate {rate}");
        let (all, _) = tracker(TrackerOptions { num_queries: 400, ..noise_free() });
        assert_eq!(all.track(&Star { members: vec![1, 2] }).unwrap().len(), 400);
        // Every member observation dropped: no track has two observations.
        let (none, _) = tracker(TrackerOptions { dropout: 1.0, num_queries: 50, ..noise_free() });
        assert!(none.track(&Star { members: vec![1, 2] }).unwrap().is_empty());
        let bad = TrackerOptions::from_toml(&toml::from_str("dropout = 2.0").unwrap(), 0);
        assert!(bad.is_err());
        let unknown = TrackerOptions::from_toml(&toml::from_str("noise = 1.0").unwrap(), 0).unwrap_err();
        assert!(unknown.to_string().contains("known keys"), "{unknown}");
    }
}
