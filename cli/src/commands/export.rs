//! `gluemap export`: a model in the formats the next tools read (nerfstudio / gsplat /
//! splatfacto `transforms.json`, undistorted PINHOLE images + model, a points PLY). A thin wrapper over `gluemap_interop`.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use gluemap_interop::nerfstudio::{write_nerfstudio, NerfstudioError};
use gluemap_interop::ply::write_points_ply;
use gluemap_interop::undistort::{write_undistorted, UndistortError, UndistortOptions};

use super::model::read_model_arg;
use crate::exit::{CliError, InputContext};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ExportFormat {
    /// `<output>/transforms.json` + `sparse_pc.ply` in nerfstudio's convention (docs/export.md).
    Nerfstudio,
    /// `<output>/images/` undistorted to PINHOLE cameras and `<output>/sparse/` the matching
    /// model, as COLMAP's image_undistorter (what 3DGS / gsplat read; needs --images).
    Undistorted,
    /// The 3D points as a binary PLY file `<output>` (COLMAP's model_converter --output_type PLY).
    Ply,
}

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The COLMAP sparse model (folder with cameras/images/points3D .bin or .txt).
    #[arg(long, value_name = "DIR")]
    pub input: PathBuf,
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// Output folder (nerfstudio) or file (ply).
    #[arg(long, value_name = "PATH")]
    pub output: PathBuf,
    /// The images the model was made from: linked as `<output>/images` (nerfstudio), read and
    /// undistorted (undistorted).
    #[arg(long, value_name = "DIR")]
    pub images: Option<PathBuf>,
}

pub fn run(args: ExportArgs) -> Result<(), CliError> {
    let rec = read_model_arg(&args.input, "--input")?;
    match args.format {
        ExportFormat::Nerfstudio => {
            if let Some(images) = &args.images {
                if !images.is_dir() {
                    return Err(CliError::input(anyhow::anyhow!("--images {}: not a folder", images.display())));
                }
            }
            write_nerfstudio(&rec, &args.output, args.images.as_deref()).map_err(|e| match &e {
                NerfstudioError::UnsupportedCamera { .. } | NerfstudioError::Empty => {
                    CliError::input(anyhow::anyhow!("--input {}: {e}", args.input.display()))
                }
                NerfstudioError::Io { error, .. } if error.kind() == std::io::ErrorKind::AlreadyExists => {
                    CliError::input(e)
                }
                _ => CliError::failure(e),
            })?;
            println!(
                "wrote {} ({} frames) and sparse_pc.ply ({} points)",
                args.output.join("transforms.json").display(),
                rec.registered_image_ids().len(),
                rec.points3d.len()
            );
        }
        ExportFormat::Undistorted => {
            let Some(images) = &args.images else {
                return Err(CliError::usage(
                    "--format undistorted needs --images DIR (the images the model was made from)",
                ));
            };
            if !images.is_dir() {
                return Err(CliError::input(anyhow::anyhow!("--images {}: not a folder", images.display())));
            }
            let und =
                write_undistorted(&rec, images, &args.output, &UndistortOptions::default()).map_err(|e| match &e {
                    UndistortError::Io { .. } => CliError::failure(e),
                    _ => CliError::input(e),
                })?;
            for cam in und.cameras.values() {
                tracing::info!(
                    "camera {}: PINHOLE {}×{}, {}",
                    cam.camera_id,
                    cam.width,
                    cam.height,
                    cam.params_to_string()
                );
            }
            println!(
                "wrote {} undistorted images to {} and the model to {}",
                und.registered_image_ids().len(),
                args.output.join("images").display(),
                args.output.join("sparse").display()
            );
        }
        ExportFormat::Ply => {
            write_points_ply(&rec, &args.output).failed()?;
            println!("wrote {} points to {}", rec.points3d.len(), args.output.display());
        }
    }
    Ok(())
}
