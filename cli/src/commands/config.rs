//! `gluemap config`: print the defaults, or check a file.

use std::path::PathBuf;

use clap::Args;
use gluemap_core::pipeline::config::PipelineConfig;

use crate::exit::{CliError, InputContext};

#[derive(Args, Debug)]
pub struct ConfigArgs {
    /// Print a complete, commented config file with every default.
    #[arg(long)]
    print_defaults: bool,
    /// Parse and validate a config file (with any --set overrides), then print the effective config.
    #[arg(long, value_name = "FILE")]
    check: Option<PathBuf>,
    /// Override a key, e.g. `--set run.seed=3` (with --check or --print-defaults).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
}

pub fn run(args: ConfigArgs) -> Result<(), CliError> {
    if args.print_defaults {
        if args.set.is_empty() {
            print!("{}", PipelineConfig::print_defaults());
        } else {
            let cfg = PipelineConfig::defaults_with(&args.set).bad_input()?;
            print!("{}", toml::to_string(&cfg).failed()?);
        }
        return Ok(());
    }
    if let Some(path) = args.check {
        let cfg = PipelineConfig::load(&path, &args.set).bad_input()?;
        print!("{}", toml::to_string(&cfg).failed()?);
        return Ok(());
    }
    Err(CliError::usage("gluemap config: pass --print-defaults or --check FILE"))
}
