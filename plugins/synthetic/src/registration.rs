//! The built-in plugin entry: `[local] backend = "synthetic"` with `[local.options]`.
//!
//! ```toml
//! [local]
//! backend = "synthetic"
//! [local.options]
//! preset = "pi3-like"        # exact | pi3-like | vggt-like | mapanything-like
//! seed = 0                   # default: [run] seed
//! scene = "synth/courtyard"  # a `gluemap synth` folder (DIR/gt, DIR/depth), relative to the config
//! # or, instead of `scene`, an analytic scene built in memory (no rendering):
//! # kind = "street"; num_images = 10000; width = 640; height = 480; scene_seed = 0
//! # plus any noise-model key overriding the preset (docs/synthetic-backend.md)
//! ```

use std::path::Path;
use std::sync::Arc;

use gluemap_core::pipeline::stages::LocalReconstructor;
use gluemap_core::plugin::{
    register_builtin_local_reconstructor, BuiltinLocalReconstructor, LocalReconstructorArgs, PluginError,
};
use gluemap_synth::{build_scene, SceneKind, SceneOptions};

use crate::analytic::AnalyticSource;
use crate::source::{FolderSource, GroundTruthSource};
use crate::{SyntheticBackend, SyntheticBackendOptions, SyntheticError};

/// The keys that choose the ground-truth source (the rest are [`SyntheticBackendOptions`]).
const SOURCE_KEYS: &[&str] = &["scene", "kind", "num_images", "width", "height", "scene_seed"];

/// Registers `synthetic` as a built-in local reconstructor (idempotent).
pub fn register_builtin() {
    register_builtin_local_reconstructor(BuiltinLocalReconstructor {
        name: "synthetic",
        description:
            "simulated feedforward backend on exact ground truth (presets exact, pi3-like, vggt-like, mapanything-like)",
        create,
    });
    crate::tracker::register_builtin_tracker();
}

fn refuse(e: SyntheticError) -> PluginError {
    PluginError::Create { name: "synthetic".into(), message: e.to_string() }
}

fn create(args: &LocalReconstructorArgs<'_>) -> Result<Box<dyn LocalReconstructor>, PluginError> {
    let options = SyntheticBackendOptions::from_toml(args.options, args.seed, SOURCE_KEYS).map_err(refuse)?;
    let source = source_from_toml(args.options, args.base_dir).map_err(refuse)?;
    Ok(Box::new(SyntheticBackend::new(source, options).map_err(refuse)?))
}

/// The ground-truth source named by the options: `scene = DIR`, or `kind = …` (+ size, seed).
pub fn source_from_toml(t: &toml::Table, base_dir: &Path) -> Result<Arc<dyn GroundTruthSource>, SyntheticError> {
    let uint = |k: &str| -> Result<Option<u64>, SyntheticError> {
        match t.get(k) {
            None => Ok(None),
            Some(toml::Value::Integer(i)) if *i >= 0 => Ok(Some(*i as u64)),
            Some(v) => Err(SyntheticError::BadOption(format!("{k} = {v}: must be an integer ≥ 0"))),
        }
    };
    match (t.get("scene"), t.get("kind")) {
        (Some(_), Some(_)) => Err(SyntheticError::BadOption("give either 'scene' (a folder) or 'kind', not both".into())),
        (Some(toml::Value::String(dir)), None) => {
            for k in &SOURCE_KEYS[2..] {
                if t.contains_key(*k) {
                    return Err(SyntheticError::BadOption(format!("'{k}' only applies with 'kind', not with 'scene'")));
                }
            }
            let p = Path::new(dir);
            let p = if p.is_absolute() { p.to_path_buf() } else { base_dir.join(p) };
            Ok(Arc::new(FolderSource::open(&p)?))
        }
        (Some(v), None) => Err(SyntheticError::BadOption(format!("scene = {v}: must be a folder path"))),
        (None, Some(toml::Value::String(kind))) => {
            let kind: SceneKind = kind.parse().map_err(|e| SyntheticError::BadOption(format!("kind = \"{kind}\": {e}")))?;
            let mut o = SceneOptions::new(kind);
            let small = |k: &str, v: u64| u32::try_from(v).map_err(|_| SyntheticError::BadOption(format!("{k} = {v} is too large")));
            if let Some(n) = uint("num_images")? {
                o.num_images = n as usize;
            }
            if let Some(w) = uint("width")? {
                o.width = small("width", w)?;
            }
            if let Some(h) = uint("height")? {
                o.height = small("height", h)?;
            }
            if let Some(s) = uint("scene_seed")? {
                o.seed = s;
            }
            let scene = build_scene(&o).map_err(|e| SyntheticError::BadOption(format!("kind = \"{kind}\": {e}")))?;
            Ok(Arc::new(AnalyticSource { scene }))
        }
        (None, Some(v)) => Err(SyntheticError::BadOption(format!("kind = {v}: must be a scene kind name"))),
        (None, None) => Err(SyntheticError::BadOption(
            "no ground truth: set [local.options] scene = \"DIR\" (a `gluemap synth` folder) or kind = \"courtyard\" (…)".into(),
        )),
    }
}
