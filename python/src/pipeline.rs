//! The pipeline and its tools from Python: `evaluate` (COLMAP's benchmark AUC and the other
//! protocols of `gluemap eval`), `run` (`gluemap --config`), `merge_stars` (`gluemap
//! merge-stars`) and `synth` (`gluemap synth`). Each is the library code the CLI wraps.

use std::path::{Path, PathBuf};

use gluemap_core::estimators::intrinsics_averaging::IntrinsicsMode;
use gluemap_core::estimators::motion_averaging::MergeOptions;
use gluemap_core::estimators::star_simulation::StarSimulationOptions;
use gluemap_core::eval::{evaluate_components, Protocol};
use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_interop::model::ModelFormat;
use gluemap_pipeline::progress::Progress;
use gluemap_pipeline::star_files::{self, ReadStarSetOptions};
use gluemap_pipeline::{PipelineError, RunOptions};
use gluemap_synth::options::{SceneKind, SceneOptions};
use pyo3::prelude::*;

use crate::errors;
use crate::model::{models_arg, Reconstruction};

fn pipeline_error(e: PipelineError) -> PyErr {
    if e.is_bad_input() {
        errors::input(e)
    } else {
        errors::failure(e)
    }
}

/// Python's `json.loads` of a JSON text (the library's reports are JSON values).
fn json_to_py(py: Python<'_>, value: &serde_json::Value) -> PyResult<Py<PyAny>> {
    Ok(py.import("json")?.call_method1("loads", (value.to_string(),))?.unbind())
}

/// `evaluate(gt, model, protocol="colmap", thresholds=(1, 3, 5))`: relative-pose AUC of
/// `model` (a Reconstruction, a list of them — a mapper's components, scored together — or a
/// path of a model or of a folder of models) against `gt` (a Reconstruction or a path),
/// images matched by name, as `gluemap eval --json` reports it (a dict: `auc` keyed by the
/// threshold, `registered`, `total`, …). Protocols: colmap, colmap-step, vggt, gluemap-ref.
#[pyfunction]
#[pyo3(signature = (gt, model, protocol="colmap", thresholds=vec![1.0, 3.0, 5.0]))]
pub fn evaluate(
    py: Python<'_>,
    gt: &Bound<'_, PyAny>,
    model: &Bound<'_, PyAny>,
    protocol: &str,
    thresholds: Vec<f64>,
) -> PyResult<Py<PyAny>> {
    let protocol: Protocol = protocol.parse().map_err(errors::input)?;
    let mut gt_models = models_arg(py, gt)?;
    if gt_models.len() != 1 {
        return Err(errors::input(format!("gt: expected one model, got {}", gt_models.len())));
    }
    let gt = gt_models.remove(0);
    let models = models_arg(py, model)?;
    let report = py.detach(|| evaluate_components(&gt, &models, protocol, &thresholds)).map_err(errors::input)?;
    json_to_py(py, &report.to_json())
}

/// The configuration from a TOML path or from a dict (parsed as the same TOML; relative paths
/// resolve against the current directory).
fn load_config(py: Python<'_>, config: &Bound<'_, PyAny>, overrides: &[String]) -> PyResult<PipelineConfig> {
    if let Ok(path) = config.extract::<PathBuf>() {
        return PipelineConfig::load(&path, overrides).map_err(errors::input);
    }
    let text: String = py.import("json")?.call_method1("dumps", (config,))?.extract()?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(errors::input)?;
    let table = toml::Table::try_from(value).map_err(|e| errors::input(format!("config dict: {e}")))?;
    let toml_text = toml::to_string(&table).map_err(|e| errors::input(format!("config dict: {e}")))?;
    let base = std::env::current_dir().map_err(errors::failure)?.join("<config dict>");
    PipelineConfig::from_toml_str(&toml_text, &base, overrides).map_err(errors::input)
}

/// `_run(config, overrides, from_stage)` → `(models, report_dict, output_dir)`; the Python
/// `gluemap.run` wraps it in a `RunResult`.
#[pyfunction]
#[pyo3(signature = (config, overrides=vec![], from_stage=None))]
pub fn run(
    py: Python<'_>,
    config: &Bound<'_, PyAny>,
    overrides: Vec<String>,
    from_stage: Option<String>,
) -> PyResult<(Vec<Reconstruction>, Py<PyAny>, PathBuf)> {
    let cfg = load_config(py, config, &overrides)?;
    let options = RunOptions { from: from_stage, progress: Progress { hidden: true } };
    let report = py.detach(|| gluemap_pipeline::run(&cfg, &options)).map_err(pipeline_error)?;
    let out = cfg.resolve(&cfg.run.output);
    let sparse = out.join("sparse");
    let models = py.detach(|| read_numbered(&sparse))?;
    Ok((models, json_to_py(py, &report.to_json())?, out))
}

/// `<out>/sparse/0, 1, …` (the run's models; `coarse/` is not one).
fn read_numbered(sparse: &Path) -> PyResult<Vec<Reconstruction>> {
    let mut models = Vec::new();
    for k in 0.. {
        let dir = sparse.join(k.to_string());
        if !dir.is_dir() {
            break;
        }
        models.push(gluemap_interop::model::read_model(&dir).map_err(errors::failure)?.into());
    }
    Ok(models)
}

/// `default_config()`: every key with its default, as a dict (`gluemap config --print-defaults`).
#[pyfunction]
pub fn default_config(py: Python<'_>) -> PyResult<Py<PyAny>> {
    let table = PipelineConfig::defaults_table();
    let value = serde_json::to_value(&table).map_err(errors::failure)?;
    json_to_py(py, &value)
}

/// `merge_stars(stars, output=None, intrinsics_mode="shared")`: global motion averaging of a
/// star set (a folder of COLMAP star models + `stars.toml`, docs/merge-stars.md) with the
/// default options; returns the merged models (largest first) and, with `output`, writes them
/// as `gluemap merge-stars` does (`output/0`, … and `merge_report.json`).
#[pyfunction]
#[pyo3(signature = (stars, output=None, intrinsics_mode="shared"))]
pub fn merge_stars(
    py: Python<'_>,
    stars: PathBuf,
    output: Option<PathBuf>,
    intrinsics_mode: &str,
) -> PyResult<Vec<Reconstruction>> {
    let intrinsics_mode: IntrinsicsMode = intrinsics_mode.parse().map_err(errors::input)?;
    let options = MergeOptions::default();
    let result = py.detach(|| -> PyResult<_> {
        let (set, names) =
            star_files::read_star_set(&stars, &ReadStarSetOptions { intrinsics_mode }).map_err(pipeline_error)?;
        let result = gluemap_core::estimators::motion_averaging::merge_stars(&set, &options).map_err(errors::input)?;
        if let Some(out) = &output {
            star_files::write_merge_result(out, ModelFormat::Binary, &set, &names, &options, &result)
                .map_err(pipeline_error)?;
        }
        Ok(result)
    })?;
    Ok(result.components.into_iter().map(|c| Reconstruction::from(c.reconstruction)).collect())
}

/// `simulate_stars(gt, output, rotation_noise_deg=0, direction_noise_deg=0, outlier_stars=0,
/// seed=1)`: a star set made from a ground-truth model (`gluemap merge-stars --simulate-from`):
/// each image's star of up to 25 neighbours, relative poses with the given noise, each star at
/// its own random scale; written to `output` for [`merge_stars`]. Returns the number of stars.
#[pyfunction]
#[pyo3(signature = (gt, output, rotation_noise_deg=0.0, direction_noise_deg=0.0, outlier_stars=0.0, seed=1))]
pub fn simulate_stars(
    py: Python<'_>,
    gt: PathBuf,
    output: PathBuf,
    rotation_noise_deg: f64,
    direction_noise_deg: f64,
    outlier_stars: f64,
    seed: u64,
) -> PyResult<usize> {
    if !(0.0..=1.0).contains(&outlier_stars) || rotation_noise_deg < 0.0 || direction_noise_deg < 0.0 {
        return Err(errors::input("noise must be >= 0 and outlier_stars in [0, 1]"));
    }
    let options = StarSimulationOptions {
        rotation_noise_deg,
        direction_noise_deg,
        outlier_star_fraction: outlier_stars,
        seed,
        ..Default::default()
    };
    let sim = py.detach(|| star_files::simulate_star_set(&gt, &output, &options)).map_err(pipeline_error)?;
    Ok(sim.stars.stars.len())
}

/// `synth(scene, output, num_images=None, width=None, height=None, seed=0, overwrite=False)`:
/// renders a synthetic scene with exact ground truth (`gluemap synth`: images/, depth/,
/// masks/, gt/) and returns the ground-truth model. Scenes: turntable, courtyard, room,
/// apartment, street, forward.
#[pyfunction]
#[pyo3(signature = (scene, output, num_images=None, width=None, height=None, seed=0, overwrite=false))]
#[allow(clippy::too_many_arguments)]
pub fn synth(
    py: Python<'_>,
    scene: &str,
    output: PathBuf,
    num_images: Option<usize>,
    width: Option<u32>,
    height: Option<u32>,
    seed: u64,
    overwrite: bool,
) -> PyResult<Reconstruction> {
    let kind: SceneKind = scene.parse().map_err(errors::input)?;
    let mut opts = SceneOptions::new(kind);
    opts.seed = seed;
    if let Some(n) = num_images {
        opts.num_images = n;
    }
    if let Some(w) = width {
        opts.width = w;
    }
    if let Some(h) = height {
        opts.height = h;
    }
    let scene = py.detach(|| -> PyResult<_> {
        let scene = gluemap_synth::build_scene(&opts).map_err(errors::input)?;
        gluemap_synth::writer::write_scene(&scene, &output, overwrite, &mut |_| {}).map_err(|e| match e {
            gluemap_synth::SynthError::Io { .. } | gluemap_synth::SynthError::Model { .. } => errors::failure(e),
            _ => errors::input(e),
        })?;
        Ok(scene)
    })?;
    Ok(scene.reconstruction.into())
}
