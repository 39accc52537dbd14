//! Presets (named by the regime they imitate) and the noise model of the simulated backend.
//!
//! Every standard deviation here is one of a zero-mean Gaussian; see docs/synthetic-backend.md
//! for the table of presets and how `pi3-like`, `vggt-like` and `mapanything-like` were
//! calibrated against the paper's feedforward rows.

use std::fmt;
use std::str::FromStr;

use gluemap_core::estimators::star_simulation::PoseNoise;

use crate::SyntheticError;

/// A named noise regime.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Preset {
    /// No noise, no artefacts, no failures: ground truth up to the star scale (for tests).
    Exact,
    /// π³ (the paper's backbone, §3.2): the most accurate feedforward regime.
    Pi3Like,
    /// VGGT: noisier poses than π³ (paper Table 1).
    VggtLike,
    /// MapAnything: the noisiest of the three (paper Table 1).
    MapAnythingLike,
}

pub const ALL_PRESETS: [Preset; 4] = [Preset::Exact, Preset::Pi3Like, Preset::VggtLike, Preset::MapAnythingLike];

impl Preset {
    pub fn name(self) -> &'static str {
        match self {
            Self::Exact => "exact",
            Self::Pi3Like => "pi3-like",
            Self::VggtLike => "vggt-like",
            Self::MapAnythingLike => "mapanything-like",
        }
    }

    /// The preset's noise model (values and their calibration: docs/synthetic-backend.md).
    pub fn noise(self) -> NoiseModel {
        match self {
            Self::Exact => NoiseModel::exact(),
            // Pose σ's calibrated so that all-pairs AUC@1/3/5 inside the stars lands on the
            // paper's ETH3D rows (π³ 13.2 / 36.1 / 48.9, VGGT 8.6 / 24.0 / 35.0,
            // MapAnything 5.1 / 11.1 / 18.3); bench/synthetic/README.md has the measurement.
            Self::Pi3Like => NoiseModel {
                pose: PoseNoise {
                    rotation_noise_deg: 0.75,
                    direction_noise_deg: 1.5,
                    baseline_noise_rel: 0.05,
                    focal_noise_rel: 0.03,
                },
                difficulty_spread: 1.0,
                outlier_star_fraction: 0.03,
                doppelganger_fraction: 0.05,
                depth_noise_rel: 0.01,
                depth_field_rel: 0.03,
                depth_field_cells: 4,
                edge_threshold_rel: 0.1,
                edge_bleed_px: 1,
                flying_pixel_fraction: 0.3,
                ..NoiseModel::exact()
            },
            Self::VggtLike => NoiseModel {
                pose: PoseNoise {
                    rotation_noise_deg: 1.2,
                    direction_noise_deg: 2.4,
                    baseline_noise_rel: 0.08,
                    focal_noise_rel: 0.05,
                },
                difficulty_spread: 1.0,
                outlier_star_fraction: 0.05,
                doppelganger_fraction: 0.1,
                depth_noise_rel: 0.015,
                depth_field_rel: 0.05,
                depth_field_cells: 4,
                edge_threshold_rel: 0.1,
                edge_bleed_px: 2,
                flying_pixel_fraction: 0.4,
                ..NoiseModel::exact()
            },
            Self::MapAnythingLike => NoiseModel {
                pose: PoseNoise {
                    rotation_noise_deg: 3.2,
                    direction_noise_deg: 6.4,
                    baseline_noise_rel: 0.12,
                    focal_noise_rel: 0.08,
                },
                difficulty_spread: 1.6,
                outlier_star_fraction: 0.2,
                doppelganger_fraction: 0.15,
                depth_noise_rel: 0.02,
                depth_field_rel: 0.08,
                depth_field_cells: 4,
                edge_threshold_rel: 0.1,
                edge_bleed_px: 2,
                flying_pixel_fraction: 0.5,
                ..NoiseModel::exact()
            },
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = SyntheticError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ALL_PRESETS.iter().copied().find(|p| p.name() == s).ok_or_else(|| {
            SyntheticError::BadOption(format!(
                "unknown preset '{s}' (available: {})",
                ALL_PRESETS.iter().map(|p| p.name()).collect::<Vec<_>>().join(", ")
            ))
        })
    }
}

/// What the simulated backend does to the ground truth of one star.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    /// Member pose and focal noise (the model of `gluemap_core::estimators::star_simulation`).
    pub pose: PoseNoise,
    /// Per-star difficulty: every pose σ of a star is multiplied by `exp(spread · N(0, 1))`, so
    /// a few stars are much worse than the median (the heavy tail of real feedforward errors).
    pub difficulty_spread: f64,
    /// The star's unknown scale `s_l` is log-uniform in this range (star units = `s_l` × GT units).
    pub scale_range: (f64, f64),
    /// Probability that a star is an outlier: every member gets a uniformly random rotation and
    /// direction (the baseline length is kept).
    pub outlier_star_fraction: f64,
    /// Probability that a member (not the centre) is placed at its symmetric twin's pose, under
    /// one of the scene's symmetries (only where the scene has symmetries).
    pub doppelganger_fraction: f64,
    /// Per-pixel multiplicative depth noise: `D ← D · (1 + σ N(0, 1))`.
    pub depth_noise_rel: f64,
    /// Spatially correlated multiplicative depth noise: `D ← D · exp(F(u, v))`, `F` the bilinear
    /// interpolation of a coarse grid of `N(0, σ²)` values.
    pub depth_field_rel: f64,
    /// Cells of that grid along the longer image side.
    pub depth_field_cells: u32,
    /// A 4-neighbour depth jump `|z_a − z_b| > τ · min(z_a, z_b)` is a discontinuity.
    pub edge_threshold_rel: f64,
    /// Width (pixels of the depth map) of the artefact band around discontinuities; 0 = none.
    pub edge_bleed_px: u32,
    /// Fraction of the band's pixels that become flying pixels (depth between the near and the
    /// far side); the band's other far-side pixels take the near depth (foreground bleeding).
    pub flying_pixel_fraction: f64,
}

impl NoiseModel {
    /// No noise at all; star scales still log-uniform in ×0.1–×10.
    pub fn exact() -> Self {
        Self {
            pose: PoseNoise::default(),
            difficulty_spread: 0.0,
            scale_range: (0.1, 10.0),
            outlier_star_fraction: 0.0,
            doppelganger_fraction: 0.0,
            depth_noise_rel: 0.0,
            depth_field_rel: 0.0,
            depth_field_cells: 4,
            edge_threshold_rel: 0.1,
            edge_bleed_px: 0,
            flying_pixel_fraction: 0.0,
        }
    }

    /// Checks every value's range; names the offending key.
    pub fn validate(&self) -> Result<(), SyntheticError> {
        let bad = |k: &str, v: f64, want: &str| Err(SyntheticError::BadOption(format!("{k} = {v}: must be {want}")));
        for (k, v) in [
            ("rotation_noise_deg", self.pose.rotation_noise_deg),
            ("direction_noise_deg", self.pose.direction_noise_deg),
            ("baseline_noise_rel", self.pose.baseline_noise_rel),
            ("focal_noise_rel", self.pose.focal_noise_rel),
            ("difficulty_spread", self.difficulty_spread),
            ("depth_noise_rel", self.depth_noise_rel),
            ("depth_field_rel", self.depth_field_rel),
            ("edge_threshold_rel", self.edge_threshold_rel),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(k, v, "a finite number ≥ 0");
            }
        }
        for (k, v) in [
            ("outlier_star_fraction", self.outlier_star_fraction),
            ("doppelganger_fraction", self.doppelganger_fraction),
            ("flying_pixel_fraction", self.flying_pixel_fraction),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(k, v, "in [0, 1]");
            }
        }
        let (lo, hi) = self.scale_range;
        if !(lo > 0.0 && hi >= lo && hi.is_finite()) {
            return Err(SyntheticError::BadOption(format!("scale_range = [{lo}, {hi}]: must satisfy 0 < lo ≤ hi")));
        }
        if self.depth_field_cells == 0 {
            return Err(SyntheticError::BadOption("depth_field_cells = 0: must be ≥ 1".into()));
        }
        Ok(())
    }
}

/// Options of [`crate::SyntheticBackend`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyntheticBackendOptions {
    /// The regime the noise came from (informative once `noise` is overridden).
    pub preset: Preset,
    pub noise: NoiseModel,
    /// Seed of every random choice; star `l` draws from `hash(seed, centre image id)`.
    pub seed: u64,
    /// Longer side of the simulated depth maps (π³ / VGGT infer at 518); 0 = no depth.
    pub depth_max_side: u32,
}

impl SyntheticBackendOptions {
    pub fn from_preset(preset: Preset, seed: u64) -> Self {
        Self { preset, noise: preset.noise(), seed, depth_max_side: 518 }
    }

    /// Options from a TOML table (`[local.options]`): `preset` (default `pi3-like`), `seed`
    /// (default `default_seed`), `depth_max_side`, and any [`NoiseModel`] field by name
    /// (`scale_range = [lo, hi]`) overriding the preset. Keys in `ignore` (the source keys) are
    /// skipped; any other key is an error naming it.
    pub fn from_toml(table: &toml::Table, default_seed: u64, ignore: &[&str]) -> Result<Self, SyntheticError> {
        let preset = match table.get("preset") {
            None => Preset::Pi3Like,
            Some(toml::Value::String(s)) => s.parse()?,
            Some(v) => return Err(SyntheticError::BadOption(format!("preset = {v}: must be a string"))),
        };
        let mut o = Self::from_preset(preset, default_seed);
        for (key, value) in table {
            let float = || -> Result<f64, SyntheticError> {
                match value {
                    toml::Value::Float(f) => Ok(*f),
                    toml::Value::Integer(i) => Ok(*i as f64),
                    v => Err(SyntheticError::BadOption(format!("{key} = {v}: must be a number"))),
                }
            };
            let uint = || -> Result<u64, SyntheticError> {
                match value {
                    toml::Value::Integer(i) if *i >= 0 => Ok(*i as u64),
                    v => Err(SyntheticError::BadOption(format!("{key} = {v}: must be an integer ≥ 0"))),
                }
            };
            let n = &mut o.noise;
            match key.as_str() {
                "preset" => {}
                k if ignore.contains(&k) => {}
                "seed" => o.seed = uint()?,
                "depth_max_side" => {
                    o.depth_max_side = u32::try_from(uint()?)
                        .map_err(|_| SyntheticError::BadOption("depth_max_side is too large".into()))?
                }
                "rotation_noise_deg" => n.pose.rotation_noise_deg = float()?,
                "direction_noise_deg" => n.pose.direction_noise_deg = float()?,
                "baseline_noise_rel" => n.pose.baseline_noise_rel = float()?,
                "focal_noise_rel" => n.pose.focal_noise_rel = float()?,
                "difficulty_spread" => n.difficulty_spread = float()?,
                "outlier_star_fraction" => n.outlier_star_fraction = float()?,
                "doppelganger_fraction" => n.doppelganger_fraction = float()?,
                "depth_noise_rel" => n.depth_noise_rel = float()?,
                "depth_field_rel" => n.depth_field_rel = float()?,
                "depth_field_cells" => {
                    n.depth_field_cells = u32::try_from(uint()?)
                        .map_err(|_| SyntheticError::BadOption("depth_field_cells is too large".into()))?
                }
                "edge_threshold_rel" => n.edge_threshold_rel = float()?,
                "edge_bleed_px" => {
                    n.edge_bleed_px = u32::try_from(uint()?)
                        .map_err(|_| SyntheticError::BadOption("edge_bleed_px is too large".into()))?
                }
                "flying_pixel_fraction" => n.flying_pixel_fraction = float()?,
                "scale_range" => {
                    let arr = value
                        .as_array()
                        .filter(|a| a.len() == 2)
                        .ok_or_else(|| SyntheticError::BadOption(format!("scale_range = {value}: must be [lo, hi]")))?;
                    let num = |v: &toml::Value| v.as_float().or_else(|| v.as_integer().map(|i| i as f64));
                    match (num(&arr[0]), num(&arr[1])) {
                        (Some(lo), Some(hi)) => n.scale_range = (lo, hi),
                        _ => {
                            return Err(SyntheticError::BadOption(format!(
                                "scale_range = {value}: must be two numbers"
                            )))
                        }
                    }
                }
                other => {
                    return Err(SyntheticError::BadOption(format!(
                        "unknown option '{other}' of the synthetic backend (see docs/synthetic-backend.md)"
                    )))
                }
            }
        }
        o.noise.validate()?;
        Ok(o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_round_trip_and_validate() {
        for p in ALL_PRESETS {
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
            p.noise().validate().unwrap();
        }
        assert!("pi4".parse::<Preset>().unwrap_err().to_string().contains("pi3-like"));
        // The regimes are ordered: π³ is the most accurate of the three.
        let r = |p: Preset| p.noise().pose.rotation_noise_deg;
        assert!(
            r(Preset::Exact) == 0.0
                && r(Preset::Pi3Like) < r(Preset::VggtLike)
                && r(Preset::VggtLike) < r(Preset::MapAnythingLike)
        );
    }

    #[test]
    fn toml_overrides_and_errors() {
        let t: toml::Table = toml::from_str(
            "preset = \"vggt-like\"\nseed = 9\nrotation_noise_deg = 0.5\nscale_range = [1, 2]\nscene = \"x\"",
        )
        .unwrap();
        let o = SyntheticBackendOptions::from_toml(&t, 1, &["scene"]).unwrap();
        assert_eq!(o.preset, Preset::VggtLike);
        assert_eq!(o.seed, 9);
        assert_eq!(o.noise.pose.rotation_noise_deg, 0.5);
        assert_eq!(o.noise.pose.direction_noise_deg, Preset::VggtLike.noise().pose.direction_noise_deg);
        assert_eq!(o.noise.scale_range, (1.0, 2.0));
        let t: toml::Table = toml::from_str("colour = 1").unwrap();
        assert!(SyntheticBackendOptions::from_toml(&t, 1, &[]).unwrap_err().to_string().contains("colour"));
        let t: toml::Table = toml::from_str("outlier_star_fraction = 2.0").unwrap();
        assert!(SyntheticBackendOptions::from_toml(&t, 1, &[])
            .unwrap_err()
            .to_string()
            .contains("outlier_star_fraction"));
        let t: toml::Table = toml::from_str("").unwrap();
        assert_eq!(
            SyntheticBackendOptions::from_toml(&t, 4, &[]).unwrap(),
            SyntheticBackendOptions::from_preset(Preset::Pi3Like, 4)
        );
    }
}
