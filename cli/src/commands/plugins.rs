//! `gluemap plugins list`.

use std::path::PathBuf;

use clap::Subcommand;
use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::plugin::{PluginRegistry, ALL_PLUGIN_KINDS};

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
    let mut registry = match &config {
        Some(path) => {
            let cfg = PipelineConfig::load(path, &[]).bad_input()?;
            PluginRegistry::with_dynamic(&cfg.plugins.load, &cfg.base_dir).bad_input()?
        }
        None => PluginRegistry::new(),
    };
    for p in &load {
        registry.load(p).bad_input()?;
    }
    let all = registry.list();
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
        }
    }
    Ok(())
}
