//! `gluemap doctor`: a thin wrapper over `gluemap_pipeline::doctor`.

use std::path::PathBuf;

use clap::Args;
use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::plugin::PluginRegistry;
use gluemap_pipeline::doctor::{diagnose, DoctorInputs};

use crate::exit::{CliError, InputContext};

#[derive(Args, Debug)]
pub struct DoctorArgs {
    /// A pipeline config: its `[plugins] load` and its `[local]` Python backend (interpreter,
    /// adapter options such as the weights) are checked.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The Python interpreter whose environment the adapters would run in (default: the
    /// config's `python_executable`, else `$VIRTUAL_ENV`, else `python3`).
    #[arg(long, value_name = "EXE")]
    python: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: DoctorArgs) -> Result<(), CliError> {
    let config = match &args.config {
        Some(path) => Some(PipelineConfig::load(path, &[]).bad_input()?),
        None => None,
    };
    let registry = match &config {
        Some(cfg) => PluginRegistry::with_dynamic(&cfg.plugins.load, &cfg.base_dir).bad_input()?,
        None => PluginRegistry::new(),
    };
    let report = diagnose(&DoctorInputs { config: config.as_ref(), registry: Some(&registry), python: args.python });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report).failed()?);
    } else {
        print!("{}", report.to_text());
    }
    Ok(())
}
