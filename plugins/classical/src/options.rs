//! Options of the classical local reconstructor (`[local.options]` with `backend = "classical"`).
//!
//! ```toml
//! [local]
//! backend = "classical"
//! [local.options]
//! min_inliers = 30            # verified inliers / PnP inliers / final observations per member
//! min_tri_angle_deg = 1.5     # triangulation check (largest pairwise angle of a point)
//! init_good_angle_deg = 4.0   # initial-pair score saturates at this median angle
//! max_reproj_error_px = 4.0   # triangulation check and post-BA filter
//! pnp_max_error_px = 8.0      # P3P LO-RANSAC inlier threshold
//! pnp_min_inlier_ratio = 0.25
//! relative_pose_fallback = true
//! local_ba = true
//! ba_iterations = 30
//! ba_passes = 2
//! ba_huber_px = 1.0
//! ba_max_points = 3000
//! refine_intrinsics = false
//! deterministic_ba = true
//! seed = 0                    # default: [run] seed
//! ```

/// Every key [`ClassicalOptions::from_toml`] accepts.
pub const OPTION_KEYS: &[&str] = &[
    "min_inliers",
    "min_tri_angle_deg",
    "init_good_angle_deg",
    "max_reproj_error_px",
    "pnp_max_error_px",
    "pnp_min_inlier_ratio",
    "relative_pose_fallback",
    "local_ba",
    "ba_iterations",
    "ba_passes",
    "ba_huber_px",
    "ba_max_points",
    "refine_intrinsics",
    "deterministic_ba",
    "seed",
];

/// Options of [`crate::ClassicalReconstructor`].
#[derive(Debug, Clone, PartialEq)]
pub struct ClassicalOptions {
    /// A member is considered when its verified pair with the centre has at least this many
    /// inlier matches; it is registered when PnP (or the relative-pose fallback) is supported
    /// by at least this many correspondences, and kept when at least this many of its
    /// observations survive the final filter.
    pub min_inliers: usize,
    /// A point is triangulated only if the largest angle between two of its rays is at least
    /// this (degrees).
    pub min_tri_angle_deg: f64,
    /// Initial-pair score `n_inliers · min(1, median_angle / init_good_angle_deg)` (degrees).
    pub init_good_angle_deg: f64,
    /// Largest reprojection error (pixels) of an observation, at triangulation and after BA.
    pub max_reproj_error_px: f64,
    /// Inlier threshold (pixels) of the P3P LO-RANSAC.
    pub pnp_max_error_px: f64,
    /// Minimum inlier ratio assumed by the PnP RANSAC (bounds its number of trials).
    pub pnp_min_inlier_ratio: f64,
    /// Register a member that PnP cannot register from its verified relative pose, scaled by
    /// the median depth ratio of the shared points.
    pub relative_pose_fallback: bool,
    /// Run the local bundle adjustment.
    pub local_ba: bool,
    /// Levenberg–Marquardt iterations per BA pass.
    pub ba_iterations: usize,
    /// BA passes; after each, observations above `max_reproj_error_px` are removed, and the
    /// next pass runs only if something was removed.
    pub ba_passes: usize,
    /// Huber loss scale of the BA (pixels).
    pub ba_huber_px: f64,
    /// At most about this many points enter the BA (every k-th point, plus all points of
    /// members with few observations); the others are re-triangulated with the adjusted poses.
    pub ba_max_points: usize,
    /// Refine focal length and distortion in the BA (principal point stays constant).
    pub refine_intrinsics: bool,
    /// Run the BA on a private one-thread rayon pool so that the result is bit-identical for
    /// any thread count (the core BA's parallel reductions are chunked by thread count). The
    /// calling thread blocks meanwhile, so no core is oversubscribed. `false`: the BA runs on
    /// the caller's pool (faster for few large stars, deterministic only per thread count).
    pub deterministic_ba: bool,
    /// Seed of the PnP RANSAC (mixed with the centre and member ids).
    pub seed: u64,
}

impl Default for ClassicalOptions {
    fn default() -> Self {
        Self {
            min_inliers: 30,
            min_tri_angle_deg: 1.5,
            init_good_angle_deg: 4.0,
            max_reproj_error_px: 4.0,
            pnp_max_error_px: 8.0,
            pnp_min_inlier_ratio: 0.25,
            relative_pose_fallback: true,
            local_ba: true,
            ba_iterations: 30,
            ba_passes: 2,
            ba_huber_px: 1.0,
            ba_max_points: 3000,
            refine_intrinsics: false,
            deterministic_ba: true,
            seed: 0,
        }
    }
}

impl ClassicalOptions {
    /// Defaults overridden by the keys of `table`; unknown keys and bad values are refused with
    /// a message naming the key.
    pub fn from_toml(table: &toml::Table) -> Result<Self, String> {
        let mut o = Self::default();
        let unknown: Vec<&str> = table.keys().map(String::as_str).filter(|k| !OPTION_KEYS.contains(k)).collect();
        if !unknown.is_empty() {
            return Err(format!(
                "classical: unknown option(s) {} (known: {})",
                unknown.join(", "),
                OPTION_KEYS.join(", ")
            ));
        }
        for (key, value) in table {
            let float = || -> Result<f64, String> {
                match value {
                    toml::Value::Float(f) => Ok(*f),
                    toml::Value::Integer(i) => Ok(*i as f64),
                    v => Err(format!("classical: {key} = {v}: must be a number")),
                }
            };
            let uint = || -> Result<u64, String> {
                match value {
                    toml::Value::Integer(i) if *i >= 0 => Ok(*i as u64),
                    v => Err(format!("classical: {key} = {v}: must be an integer ≥ 0")),
                }
            };
            let boolean = || -> Result<bool, String> {
                match value {
                    toml::Value::Boolean(b) => Ok(*b),
                    v => Err(format!("classical: {key} = {v}: must be true or false")),
                }
            };
            let size = || -> Result<usize, String> {
                usize::try_from(uint()?).map_err(|_| format!("classical: {key} is too large"))
            };
            match key.as_str() {
                "min_inliers" => o.min_inliers = size()?,
                "min_tri_angle_deg" => o.min_tri_angle_deg = float()?,
                "init_good_angle_deg" => o.init_good_angle_deg = float()?,
                "max_reproj_error_px" => o.max_reproj_error_px = float()?,
                "pnp_max_error_px" => o.pnp_max_error_px = float()?,
                "pnp_min_inlier_ratio" => o.pnp_min_inlier_ratio = float()?,
                "relative_pose_fallback" => o.relative_pose_fallback = boolean()?,
                "local_ba" => o.local_ba = boolean()?,
                "ba_iterations" => o.ba_iterations = size()?,
                "ba_passes" => o.ba_passes = size()?,
                "ba_huber_px" => o.ba_huber_px = float()?,
                "ba_max_points" => o.ba_max_points = size()?,
                "refine_intrinsics" => o.refine_intrinsics = boolean()?,
                "deterministic_ba" => o.deterministic_ba = boolean()?,
                "seed" => o.seed = uint()?,
                _ => unreachable!("unknown keys were refused above"),
            }
        }
        o.validate()?;
        Ok(o)
    }

    /// Checks ranges: thresholds finite and positive, ratios in (0, 1], counts large enough.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("init_good_angle_deg", self.init_good_angle_deg),
            ("max_reproj_error_px", self.max_reproj_error_px),
            ("pnp_max_error_px", self.pnp_max_error_px),
            ("ba_huber_px", self.ba_huber_px),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("classical: {name} = {v}: must be a finite number > 0"));
            }
        }
        if !(self.min_tri_angle_deg.is_finite() && (0.0..90.0).contains(&self.min_tri_angle_deg)) {
            return Err(format!("classical: min_tri_angle_deg = {}: must be in [0, 90)", self.min_tri_angle_deg));
        }
        if !(self.pnp_min_inlier_ratio > 0.0 && self.pnp_min_inlier_ratio <= 1.0) {
            return Err(format!("classical: pnp_min_inlier_ratio = {}: must be in (0, 1]", self.pnp_min_inlier_ratio));
        }
        if self.min_inliers < 6 {
            return Err(format!("classical: min_inliers = {}: must be at least 6 (PnP needs 6)", self.min_inliers));
        }
        if self.local_ba && (self.ba_iterations == 0 || self.ba_passes == 0) {
            return Err("classical: ba_iterations and ba_passes must be ≥ 1 when local_ba = true".into());
        }
        if self.ba_max_points < 100 {
            return Err(format!("classical: ba_max_points = {}: must be at least 100", self.ba_max_points));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_table_gives_defaults() {
        assert_eq!(ClassicalOptions::from_toml(&toml::Table::new()), Ok(ClassicalOptions::default()));
    }

    #[test]
    fn keys_override_defaults() {
        let t: toml::Table =
            toml::from_str("min_inliers = 50\npnp_max_error_px = 6\nlocal_ba = false\nseed = 7").unwrap();
        let o = ClassicalOptions::from_toml(&t).unwrap();
        assert_eq!(o.min_inliers, 50);
        assert_eq!(o.pnp_max_error_px, 6.0);
        assert!(!o.local_ba);
        assert_eq!(o.seed, 7);
        assert_eq!(o.ba_iterations, ClassicalOptions::default().ba_iterations);
    }

    #[test]
    fn unknown_keys_are_named() {
        let t: toml::Table = toml::from_str("min_inlier = 5\ncolour = 1").unwrap();
        let e = ClassicalOptions::from_toml(&t).unwrap_err();
        assert!(e.contains("min_inlier") && e.contains("colour"), "{e}");
    }

    #[test]
    fn bad_values_are_refused() {
        for src in
            ["min_inliers = -1", "min_inliers = 3", "ba_huber_px = 0", "local_ba = 1", "pnp_min_inlier_ratio = 2.0"]
        {
            let t: toml::Table = toml::from_str(src).unwrap();
            let e = ClassicalOptions::from_toml(&t).unwrap_err();
            let key = src.split(' ').next().unwrap();
            assert!(e.contains(key), "{src}: {e}");
        }
    }
}
