//! `gluemap eval --gt DIR --model DIR`: relative-pose AUC (and ATE) against ground truth.

use std::path::PathBuf;

use clap::Args;
use gluemap_core::eval::{evaluate, Protocol};

use crate::commands::model::read_model_arg;
use crate::exit::{CliError, InputContext};

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Ground-truth COLMAP model (binary or text).
    #[arg(long, value_name = "DIR")]
    gt: PathBuf,
    /// Estimated COLMAP model (binary or text).
    #[arg(long, value_name = "DIR")]
    model: PathBuf,
    /// colmap (all GT pairs, unregistered = 180°), vggt, or gluemap-ref (the paper's evaluate.py).
    #[arg(long, default_value = "colmap")]
    protocol: String,
    /// AUC thresholds in degrees, comma-separated.
    #[arg(long, default_value = "1,3,5", value_delimiter = ',')]
    thresholds: Vec<f64>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(args: EvalArgs) -> Result<(), CliError> {
    let protocol: Protocol = args.protocol.parse().bad_input()?;
    if args.thresholds.is_empty() || args.thresholds.iter().any(|t| !(t.is_finite() && *t > 0.0)) {
        return Err(CliError::usage("--thresholds must be positive numbers, e.g. 1,3,5"));
    }
    let gt = read_model_arg(&args.gt, "--gt")?;
    let est = read_model_arg(&args.model, "--model")?;
    let report = evaluate(&gt, &est, protocol, &args.thresholds).bad_input()?;
    if args.json {
        println!("{}", report.to_json_string());
    } else {
        println!("{report}");
    }
    Ok(())
}
