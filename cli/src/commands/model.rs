//! `gluemap model info|convert|compare|export-ply`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use clap::{Subcommand, ValueEnum};
use gluemap_core::eval::{evaluate, Protocol};
use gluemap_core::scene::Reconstruction;
use gluemap_interop::model::{read_model, write_model, ModelFormat};
use gluemap_interop::ply::write_points_ply;

use crate::exit::{CliError, InputContext};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FormatArg {
    Bin,
    Txt,
}

#[derive(Subcommand, Debug)]
pub enum ModelCommand {
    /// Statistics of a model (COLMAP's model_analyzer).
    Info {
        #[arg(long, value_name = "DIR")]
        input: PathBuf,
    },
    /// Convert between COLMAP binary and text (COLMAP's model_converter).
    Convert {
        #[arg(long, value_name = "DIR")]
        input: PathBuf,
        #[arg(long, value_name = "DIR")]
        output: PathBuf,
        #[arg(long, value_enum)]
        format: FormatArg,
        /// Allow --output to be the input model in the same format (replaced only once the new
        /// model is complete).
        #[arg(long)]
        overwrite: bool,
    },
    /// Compare a model with a reference: relative-pose AUC (colmap protocol) and ATE after Sim3 alignment.
    Compare {
        #[arg(long, value_name = "DIR")]
        reference: PathBuf,
        #[arg(long, value_name = "DIR")]
        input: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Export the 3D points as a binary PLY (COLMAP's model_converter --output_type PLY).
    ExportPly {
        #[arg(long, value_name = "DIR")]
        input: PathBuf,
        #[arg(long, value_name = "FILE")]
        output: PathBuf,
    },
}

/// Refuses (exit 2) an `--output` that would replace the files the model in `input` is read
/// from (same folder, same format; [`read_model`] reads `.bin` when `cameras.bin` exists),
/// unless `overwrite`. Writing the other format into the input's folder adds files beside it.
pub fn refuse_overwriting_input(
    input: &Path,
    output: &Path,
    format: ModelFormat,
    overwrite: bool,
) -> Result<(), CliError> {
    let same_folder = match (input.canonicalize(), output.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    let input_format = if input.join("cameras.bin").exists() { ModelFormat::Binary } else { ModelFormat::Text };
    if same_folder && input_format == format && !overwrite {
        return Err(CliError::usage(&format!(
            "--output {} is the input model (same folder and format); pass --overwrite to replace it (it is replaced only once the new model is complete)",
            output.display()
        )));
    }
    Ok(())
}

/// Reads a model named by a command-line option; errors are bad input (exit 2).
pub fn read_model_arg(dir: &Path, option: &str) -> Result<Reconstruction, CliError> {
    read_model(dir).map_err(|e| CliError::input(anyhow::anyhow!("{option} {}: {e}", dir.display())))
}

pub fn run(cmd: ModelCommand) -> Result<(), CliError> {
    match cmd {
        ModelCommand::Info { input } => {
            let rec = read_model_arg(&input, "--input")?;
            print_info(&rec);
            Ok(())
        }
        ModelCommand::Convert { input, output, format, overwrite } => {
            let format = match format {
                FormatArg::Bin => ModelFormat::Binary,
                FormatArg::Txt => ModelFormat::Text,
            };
            refuse_overwriting_input(&input, &output, format, overwrite)?;
            let rec = read_model_arg(&input, "--input")?;
            write_model(&rec, &output, format).failed()?;
            tracing::info!("wrote {} ({:?})", output.display(), format);
            Ok(())
        }
        ModelCommand::Compare { reference, input, json } => {
            let gt = read_model_arg(&reference, "--reference")?;
            let est = read_model_arg(&input, "--input")?;
            let report = evaluate(&gt, &est, Protocol::Colmap, &[1.0, 3.0, 5.0, 10.0]).bad_input()?;
            if json {
                println!("{}", report.to_json_string());
            } else {
                println!("{report}");
            }
            Ok(())
        }
        ModelCommand::ExportPly { input, output } => {
            let rec = read_model_arg(&input, "--input")?;
            write_points_ply(&rec, &output).failed()?;
            println!("wrote {} points to {}", rec.points3d.len(), output.display());
            Ok(())
        }
    }
}

fn print_info(rec: &Reconstruction) {
    let registered = rec.registered_image_ids();
    let mut models: BTreeMap<&str, usize> = BTreeMap::new();
    for c in rec.cameras.values() {
        *models.entry(c.model.name()).or_default() += 1;
    }
    let obs = rec.num_observations();
    println!(
        "cameras: {} ({})",
        rec.cameras.len(),
        models.iter().map(|(m, n)| format!("{n} {m}")).collect::<Vec<_>>().join(", ")
    );
    println!("rigs: {}", rec.rigs.len());
    println!("frames: {} ({} registered)", rec.frames.len(), rec.frames.values().filter(|f| f.is_registered()).count());
    println!("images: {} ({} registered)", rec.images.len(), registered.len());
    println!("points3D: {}", rec.points3d.len());
    println!("observations: {obs}");
    println!("mean track length: {:.4}", rec.mean_track_length());
    let mean_obs = if registered.is_empty() { 0.0 } else { obs as f64 / registered.len() as f64 };
    println!("mean observations per registered image: {mean_obs:.4}");
    match rec.mean_stored_reprojection_error() {
        Some(e) => println!("mean reprojection error: {e:.4} px"),
        None => println!("mean reprojection error: n/a"),
    }
}
