//! `gluemap --config pipeline.toml [--from STAGE]`: run the pipeline (`gluemap_pipeline::run`).

use std::path::Path;

use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_pipeline::progress::Progress;
use gluemap_pipeline::{RunOptions, STAGES};

use crate::exit::{CliError, InputContext};

pub fn run(config: &Path, overrides: &[String], from: Option<String>, quiet: bool) -> Result<(), CliError> {
    let cfg = PipelineConfig::load(config, overrides).bad_input()?;
    tracing::info!(
        "config {} ok; stages: {}",
        config.display(),
        STAGES.iter().map(|s| s.name).collect::<Vec<_>>().join(" → ")
    );
    let options = RunOptions { from, progress: Progress { hidden: quiet } };
    let report = gluemap_pipeline::run(&cfg, &options).map_err(|e| {
        if e.is_bad_input() {
            CliError::input(e)
        } else {
            CliError::failure(e)
        }
    })?;
    let out = cfg.resolve(&cfg.run.output);
    let total: usize = report.counts.images;
    for (k, c) in report.components.iter().enumerate() {
        println!(
            "model {}: {} / {total} images, {} points, mean track length {:.2}, mean reprojection error {:.3} px",
            out.join("sparse").join(k.to_string()).display(),
            c.registered,
            c.points,
            c.mean_track_length,
            c.mean_reprojection_error
        );
    }
    if report.components.is_empty() {
        println!("no model: no component with at least 3 images (see {})", out.join("report.json").display());
    }
    if !report.left_out.is_empty() {
        println!("{} image(s) left out (reasons in {})", report.left_out.len(), out.join("report.json").display());
    }
    if let Some(auc) = report.evaluation.get("auc") {
        let get = |t: &str| auc.get(t).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
        println!(
            "against the ground truth {}: {} / {} images registered, AUC@1 {:.2}  AUC@3 {:.2}  AUC@5 {:.2} (relative pose, colmap protocol)",
            cfg.resolve(&cfg.run.ground_truth).display(),
            report.evaluation.get("registered").and_then(|v| v.as_u64()).unwrap_or(0),
            report.evaluation.get("total").and_then(|v| v.as_u64()).unwrap_or(0),
            get("1"),
            get("3"),
            get("5")
        );
    }
    println!("report: {} ({:.1} s)", out.join("report.json").display(), report.total_seconds);
    Ok(())
}
