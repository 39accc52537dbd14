//! An external gluemap plugin: SIFT (the `gluemap-sift` crate the built-in `sift` is) behind the
//! feature-extractor ABI (kind 2), named `sift_plugin`. Built as a `cdylib`.
//!
//! It is the worked example of a feature extractor behind the plugin ABI (docs/plugins.md):
//! plain Rust behind [`gluemap_core::plugin::abi::FeatureExtractorPlugin`], made a C ABI by
//! `export_feature_extractor_plugin!`. Because it runs the same code as the built-in, a test
//! can require the features that cross the boundary to be the built-in's, bit for bit.
//!
//! Options (`[features.options]`, COLMAP's SIFT defaults when absent): `max_num_features`,
//! `max_image_size`, `first_octave`, `num_octave_levels`, `peak_threshold`, `edge_threshold`,
//! `max_num_orientations`. Extraction runs on the plugin's own thread pool (a `.so` has its own
//! rayon), all cores.

use gluemap_core::pipeline::stages::Features;
use gluemap_core::plugin::abi::{FeatureExtractorPlugin, FeatureImage, PluginState};
use gluemap_core::plugin::HOST_OPTION_KEYS;
use gluemap_sift::{Sift, SiftOptions};

const KEYS: &[&str] = &[
    "max_num_features",
    "max_image_size",
    "first_octave",
    "num_octave_levels",
    "peak_threshold",
    "edge_threshold",
    "max_num_orientations",
];

pub struct SiftExtractorPlugin {
    sift: Sift,
}

fn integer(config: &toml::Table, key: &str, default: i64, min: i64) -> Result<i64, String> {
    match config.get(key) {
        None => Ok(default),
        Some(toml::Value::Integer(v)) if *v >= min => Ok(*v),
        Some(other) => Err(format!("'{key}' must be an integer ≥ {min}, got {other}")),
    }
}

fn number(config: &toml::Table, key: &str, default: f64) -> Result<f64, String> {
    match config.get(key) {
        None => Ok(default),
        Some(toml::Value::Float(v)) if *v > 0.0 => Ok(*v),
        Some(toml::Value::Integer(v)) if *v > 0 => Ok(*v as f64),
        Some(other) => Err(format!("'{key}' must be a positive number, got {other}")),
    }
}

impl PluginState for SiftExtractorPlugin {
    fn create(config: &toml::Table) -> Result<Self, String> {
        if let Some(key) =
            config.keys().find(|k| !KEYS.contains(&k.as_str()) && !HOST_OPTION_KEYS.contains(&k.as_str()))
        {
            return Err(format!("unknown option '{key}' (sift_plugin takes {})", KEYS.join(", ")));
        }
        let d = SiftOptions::default();
        let options = SiftOptions {
            max_num_features: integer(config, "max_num_features", d.max_num_features as i64, 1)? as usize,
            max_image_size: integer(config, "max_image_size", d.max_image_size as i64, 0)? as usize,
            first_octave: integer(config, "first_octave", d.first_octave as i64, -1)? as i32,
            octave_resolution: integer(config, "num_octave_levels", d.octave_resolution as i64, 1)? as usize,
            peak_threshold: number(config, "peak_threshold", d.peak_threshold)?,
            edge_threshold: number(config, "edge_threshold", d.edge_threshold)?,
            max_num_orientations: integer(config, "max_num_orientations", d.max_num_orientations as i64, 1)? as usize,
            num_threads: 0,
            ..d
        };
        Ok(Self { sift: Sift::try_new(options).map_err(|e| e.to_string())? })
    }
}

impl FeatureExtractorPlugin for SiftExtractorPlugin {
    fn extract(&self, image: &FeatureImage<'_>) -> Result<Features, String> {
        self.sift
            .extract_features(image.width as usize, image.height as usize, image.pixels)
            .map_err(|e| format!("{}: {e}", image.name))
    }
}

gluemap_core::export_feature_extractor_plugin!(
    SiftExtractorPlugin,
    c"sift_plugin",
    c"SIFT (the built-in's code) behind the feature-extractor ABI: the worked example of a .so feature extractor"
);
