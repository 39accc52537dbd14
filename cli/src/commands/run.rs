//! `gluemap --config pipeline.toml`: run the pipeline.

use std::path::Path;

use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::pipeline::controller::{self, STAGES};

use crate::exit::{CliError, InputContext};

pub fn run(config: &Path, overrides: &[String]) -> Result<(), CliError> {
    let cfg = PipelineConfig::load(config, overrides).bad_input()?;
    tracing::info!("config {} ok; stages: {}", config.display(), STAGES.iter().map(|s| s.name).collect::<Vec<_>>().join(" → "));
    controller::run(&cfg).map_err(|e| if e.is_bad_input() { CliError::input(e) } else { CliError::failure(e) })
}
