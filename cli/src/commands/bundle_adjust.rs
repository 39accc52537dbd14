//! `gluemap bundle-adjust --input MODEL --output MODEL [...]`: bundle-adjust a COLMAP model.
//!
//! Defaults are pycolmap 4.2.1's `BundleAdjustmentOptions()` except the loss, which defaults
//! to Huber(1 px) here (pass `--loss trivial` for COLMAP's default). Prints one summary line
//! (`termination=… iterations=… initial_rms_px=… final_rms_px=… time_s=…`).
//! Exit codes: 2 for bad input (unreadable model, invalid model or options, `--output` equal
//! to the input without `--overwrite`), 1 when the solve fails.

use std::path::PathBuf;

use clap::Args;
use gluemap_core::optim::bundle_adjustment::{bundle_adjust, BaError, BundleAdjustmentOptions, LinearSolverSelection};
use gluemap_core::optim::{BuiltinLoss, LossKind};
use gluemap_interop::model::{read_model, write_model, ModelFormat};

use crate::commands::model::refuse_overwriting_input;
use crate::exit::{CliError, InputContext};

#[derive(Debug, Clone, Args)]
pub struct BundleAdjustArgs {
    /// Input COLMAP model directory (binary or text).
    #[arg(long)]
    pub input: PathBuf,
    /// Output model directory (created if missing; written whole, then swapped in).
    #[arg(long)]
    pub output: PathBuf,
    /// Allow --output to be the input model in the same format (replaced only once the
    /// adjusted model is complete).
    #[arg(long)]
    pub overwrite: bool,
    /// Output format.
    #[arg(long, default_value = "binary", value_parser = ["binary", "text"])]
    pub output_format: String,
    /// Robust loss: trivial, huber, cauchy, soft_l1, arctan, tukey.
    #[arg(long, default_value = "huber")]
    pub loss: String,
    /// Loss scale in pixels.
    #[arg(long, default_value_t = 1.0)]
    pub loss_scale: f64,
    /// Refine the focal length(s) of every camera.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub refine_focal: bool,
    /// Refine the principal point of every camera.
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub refine_principal_point: bool,
    /// Refine the distortion (extra) parameters of every camera.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub refine_extra: bool,
    /// Levenberg–Marquardt iteration cap.
    #[arg(long, default_value_t = 100)]
    pub max_iterations: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Linear solver: auto (COLMAP's choice by image count), dense, sparse, iterative.
    #[arg(long, default_value = "auto", value_parser = ["auto", "dense", "sparse", "iterative"])]
    pub solver: String,
}

pub fn run(args: BundleAdjustArgs) -> Result<(), CliError> {
    let format = if args.output_format == "text" { ModelFormat::Text } else { ModelFormat::Binary };
    refuse_overwriting_input(&args.input, &args.output, format, args.overwrite)?;
    let kind: LossKind = args.loss.parse().map_err(|e: String| CliError::input(anyhow::anyhow!("--loss: {e}")))?;
    let loss =
        BuiltinLoss::new(kind, args.loss_scale).map_err(|e| CliError::input(anyhow::anyhow!("--loss-scale: {e}")))?;
    let options = BundleAdjustmentOptions {
        refine_focal_length: args.refine_focal,
        refine_principal_point: args.refine_principal_point,
        refine_extra_params: args.refine_extra,
        loss,
        num_threads: args.threads,
        linear_solver: match args.solver.as_str() {
            "dense" => LinearSolverSelection::Dense,
            "sparse" => LinearSolverSelection::Sparse,
            "iterative" => LinearSolverSelection::Iterative,
            _ => LinearSolverSelection::Auto,
        },
        solver: {
            let mut s = BundleAdjustmentOptions::default().solver;
            s.max_num_iterations = args.max_iterations;
            s
        },
        ..Default::default()
    };
    let mut rec = read_model(&args.input).bad_input()?;
    let summary = bundle_adjust(&mut rec, &options).map_err(|e| match e {
        BaError::Solve(_) | BaError::ThreadPool(_) => CliError::failure(e),
        _ => CliError::input(e),
    })?;
    write_model(&rec, &args.output, format).failed()?;
    println!("{}", summary.line());
    Ok(())
}
