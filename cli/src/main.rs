//! `gluemap`: hybrid global Structure-from-Motion, COLMAP-compatible.
//!
//! Exit codes: 0 success, 1 failure (a stage failed or is not available), 2 bad usage or bad
//! input (a file that does not exist or cannot be parsed, an invalid option).

mod commands;
mod exit;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

use exit::CliError;

#[derive(Parser, Debug)]
#[command(name = "gluemap", version = env!("GLUEMAP_VERSION"), about = "Hybrid global Structure-from-Motion with COLMAP interop", long_about = None)]
struct Cli {
    #[command(flatten)]
    run: RunArgs,
    #[command(subcommand)]
    command: Option<Command>,
    /// More logging (-v debug, -vv trace). RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Only warnings and errors.
    #[arg(short, long, global = true)]
    quiet: bool,
    /// Log lines as JSON objects on stderr (timestamp, level, fields), one per line.
    #[arg(long, global = true)]
    log_json: bool,
}

#[derive(Args, Debug)]
struct RunArgs {
    /// Run the pipeline described by this TOML file.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Override a config key, e.g. `--set local.backend=vggt` (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
    /// Restart at this stage: it and every later stage are recomputed, earlier ones come from
    /// the cache (features, matching, view_graph, local, motion_averaging, bundle_adjustment).
    #[arg(long, value_name = "STAGE", requires = "config")]
    from: Option<String>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Inspect, convert, compare and export COLMAP sparse models.
    #[command(subcommand)]
    Model(commands::model::ModelCommand),
    /// Inspect and import COLMAP databases.
    #[command(subcommand)]
    Db(commands::db::DbCommand),
    /// Bundle-adjust a COLMAP model (defaults = pycolmap 4.2.1's BundleAdjustmentOptions, Huber loss).
    BundleAdjust(commands::bundle_adjust::BundleAdjustArgs),
    /// Extract SIFT features of a folder of images into a COLMAP database.
    Features(commands::features::FeaturesArgs),
    /// Match image pairs and verify them geometrically (COLMAP `matches` / `two_view_geometries`).
    Match(commands::matching::MatchArgs),
    /// Score a model against ground truth (relative-pose AUC, ATE).
    Eval(commands::eval::EvalArgs),
    /// Export a model for the next tool: nerfstudio/gsplat `transforms.json`, points PLY.
    Export(commands::export::ExportArgs),
    /// Print or check pipeline configuration files.
    Config(commands::config::ConfigArgs),
    /// What can run here: every plugin of every slot, the Python bridge, and each Python
    /// backend (usable or not, and why: package, weights, CUDA, versions).
    Doctor(commands::doctor::DoctorArgs),
    /// List built-in and loaded plugins.
    #[command(subcommand)]
    Plugins(commands::plugins::PluginsCommand),
    /// Merge local star reconstructions into global models (rotation + similarity averaging),
    /// or simulate a star set from a ground-truth model.
    MergeStars(commands::merge_stars::MergeStarsArgs),
    /// Render a synthetic scene with exact ground truth (images, depth, masks, GT model).
    Synth(commands::synth::SynthArgs),
    /// Print a shell completion script: `gluemap completions bash > /etc/bash_completion.d/gluemap`.
    Completions {
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
}

fn init_logging(verbose: u8, quiet: bool, json: bool) {
    let level = if quiet {
        "warn"
    } else {
        match verbose {
            0 => "info",
            1 => "debug",
            _ => "trace",
        }
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    let fmt = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false);
    let _ = if json { fmt.json().flatten_event(true).try_init() } else { fmt.try_init() };
}

/// Built-in plugin crates register their slots here (`gluemap_builtin_plugins`, shared with the
/// Python package): the core and the pipeline cannot depend on them.
pub fn register_builtin_plugins() {
    gluemap_builtin_plugins::register_builtin_plugins();
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    // The pipeline's options and a subcommand exclude each other; the global flags (-v, -q,
    // --log-json) go with either, before or after the subcommand.
    if cli.command.is_some() && (cli.run.config.is_some() || !cli.run.set.is_empty() || cli.run.from.is_some()) {
        eprintln!("error: --config, --set and --from run the pipeline and cannot be combined with a subcommand");
        return ExitCode::from(2);
    }
    init_logging(cli.verbose, cli.quiet, cli.log_json);
    register_builtin_plugins();
    let result: Result<(), CliError> = match cli.command {
        Some(Command::Model(c)) => commands::model::run(c),
        Some(Command::Db(c)) => commands::db::run(c),
        Some(Command::Eval(a)) => commands::eval::run(a),
        Some(Command::Export(a)) => commands::export::run(a),
        Some(Command::Features(a)) => commands::features::run(a),
        Some(Command::Match(a)) => commands::matching::run(a),
        Some(Command::BundleAdjust(a)) => commands::bundle_adjust::run(a),
        Some(Command::Config(a)) => commands::config::run(a),
        Some(Command::Doctor(a)) => commands::doctor::run(a),
        Some(Command::Plugins(c)) => commands::plugins::run(c),
        Some(Command::MergeStars(a)) => commands::merge_stars::run(a),
        Some(Command::Synth(a)) => commands::synth::run(a),
        Some(Command::Completions { shell }) => {
            clap_complete::generate(
                shell,
                &mut <Cli as clap::CommandFactory>::command(),
                "gluemap",
                &mut std::io::stdout(),
            );
            Ok(())
        }
        None => match cli.run.config {
            Some(path) => commands::run::run(&path, &cli.run.set, cli.run.from, cli.quiet),
            None => Err(CliError::usage("nothing to do: pass --config pipeline.toml or a subcommand (see --help)")),
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(e.code())
        }
    }
}
