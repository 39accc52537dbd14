//! `gluemap eval --gt DIR --model DIR`: relative-pose AUC (and ATE) against ground truth.
//!
//! `--model` is either one COLMAP model (a folder with `cameras.bin` or `cameras.txt`) or a
//! mapper's output folder holding several components `DIR/0`, `DIR/1`, … (e.g. `<out>/sparse`),
//! which are scored together as COLMAP's benchmark merges sub-models
//! ([`gluemap_core::eval::evaluate_components`]): pairs within one component get their
//! relative-pose error, pairs across components or with an unregistered image 180°. An empty
//! folder is an estimate with no component (nothing registered).

use std::path::{Path, PathBuf};

use anyhow::anyhow;
use clap::Args;
use gluemap_core::eval::{evaluate_components, Protocol};
use gluemap_core::scene::Reconstruction;

use crate::commands::model::read_model_arg;
use crate::exit::{CliError, InputContext};

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Ground-truth COLMAP model (binary or text).
    #[arg(long, value_name = "DIR")]
    gt: PathBuf,
    /// Estimated COLMAP model (binary or text), or a folder of components DIR/0, DIR/1, …
    /// (a mapper's `sparse/` output), all scored together.
    #[arg(long, value_name = "DIR")]
    model: PathBuf,
    /// colmap (all GT pairs, unregistered = 180°, COLMAP's benchmark AUC), colmap-step (the
    /// same with the exact step-function integral), vggt, or gluemap-ref (the paper's
    /// evaluate.py).
    #[arg(long, default_value = "colmap")]
    protocol: String,
    /// AUC thresholds in degrees, comma-separated.
    #[arg(long, default_value = "1,3,5", value_delimiter = ',')]
    thresholds: Vec<f64>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// True if `dir` holds a COLMAP model itself (what `read_model` reads).
fn read_components(dir: &Path) -> Result<Vec<Reconstruction>, CliError> {
    gluemap_interop::model::read_components(dir).map_err(|e| CliError::input(anyhow!("--model {}: {e}", dir.display())))
}

pub fn run(args: EvalArgs) -> Result<(), CliError> {
    let protocol: Protocol = args.protocol.parse().bad_input()?;
    if args.thresholds.is_empty() || args.thresholds.iter().any(|t| !(t.is_finite() && *t > 0.0)) {
        return Err(CliError::usage("--thresholds must be positive numbers, e.g. 1,3,5"));
    }
    let gt = read_model_arg(&args.gt, "--gt")?;
    let components = read_components(&args.model)?;
    let report = evaluate_components(&gt, &components, protocol, &args.thresholds).bad_input()?;
    if args.json {
        println!("{}", report.to_json_string());
    } else {
        println!("{report}");
    }
    Ok(())
}
