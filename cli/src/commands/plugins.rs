//! `gluemap plugins list`: every plugin of every slot, with its origin; under the Python
//! bridge, whether each of its adapters is usable now (`gluemap doctor`'s probe).

use std::path::PathBuf;

use clap::Subcommand;
use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::plugin::{PluginRegistry, ALL_PLUGIN_KINDS};
use gluemap_pipeline::doctor::{diagnose, DoctorInputs};

use crate::exit::{CliError, InputContext};

#[derive(Subcommand, Debug)]
pub enum PluginsCommand {
    /// List built-in plugins, and those a config file loads (`[plugins] load`) or given with --load.
    List {
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// A plugin library to load (repeatable).
        #[arg(long, value_name = "SO")]
        load: Vec<PathBuf>,
    },
}

pub fn run(cmd: PluginsCommand) -> Result<(), CliError> {
    let PluginsCommand::List { config, load } = cmd;
    let cfg = match &config {
        Some(path) => Some(PipelineConfig::load(path, &[]).bad_input()?),
        None => None,
    };
    let mut registry = match &cfg {
        Some(cfg) => PluginRegistry::with_dynamic(&cfg.plugins.load, &cfg.base_dir).bad_input()?,
        None => PluginRegistry::new(),
    };
    for p in &load {
        registry.load(p).bad_input()?;
    }
    let all = registry.list();
    // Python backends: whether each adapter of the bridge is usable now (the doctor's probe).
    let adapters = if all.iter().any(|p| p.name == "python" && p.path.is_some()) {
        let inputs = DoctorInputs { config: cfg.as_ref(), registry: Some(&registry), python: None };
        Some(diagnose(&inputs))
    } else {
        None
    };
    for kind in ALL_PLUGIN_KINDS {
        println!("{kind}:");
        let of_kind: Vec<_> = all.iter().filter(|p| p.kind == kind).collect();
        if of_kind.is_empty() {
            println!("  (none in this build yet)");
        }
        for p in of_kind {
            match &p.path {
                None => println!("  {:<16} built-in   {}", p.name, p.description),
                Some(path) => println!("  {:<16} {}   {}", p.name, path.display(), p.description),
            }
            if let (Some(report), true) = (&adapters, p.name == "python" && p.path.is_some()) {
                if let Some(problem) = &report.python.problem {
                    println!("    adapters: unknown ({problem})");
                }
                for (_, name, usable, reasons) in report.adapters().into_iter().filter(|a| a.0 == kind.to_string()) {
                    let state =
                        if usable { "usable now".to_string() } else { format!("NOT usable: {}", reasons.join("; ")) };
                    println!("    adapter {name:<14} {state}");
                }
            }
        }
    }
    Ok(())
}
