//! The `[export]` step at the end of a run: the largest `[export] max_models` models of
//! `<out>/sparse/` written to `<out>/export/<k>/` in the formats the next tools read. The
//! writers are `gluemap_interop`'s, the same `gluemap export` wraps, each of which replaces its
//! output whole (an error leaves the previous export).
//!
//! Layout per model `k`: `undistorted/{images,sparse}` (COLMAP's image_undistorter),
//! `nerfstudio/{transforms.json,sparse_pc.ply,images}`, `points3D.ply`.

use std::path::Path;

use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::scene::Reconstruction;
use gluemap_interop::nerfstudio::{write_nerfstudio, NerfstudioError};
use gluemap_interop::ply::write_points_ply;
use gluemap_interop::undistort::{write_undistorted, UndistortError, UndistortOptions};

use crate::error::{PipelineError, ResultExt};

/// What one model's export wrote, for report.json.
#[derive(Debug, Clone)]
pub struct ExportedModel {
    pub index: usize,
    pub formats: Vec<String>,
    pub dir: std::path::PathBuf,
}

/// Writes the configured exports of `models` (largest first, as in `sparse/`) below
/// `<out>/export/`. `images` is the resolved `[run] images` folder (None: not given).
pub fn export_models(
    cfg: &PipelineConfig,
    models: &[&Reconstruction],
    out: &Path,
    images: Option<&Path>,
) -> Result<Vec<ExportedModel>, PipelineError> {
    let count = match cfg.export.max_models {
        0 => models.len(),
        n => models.len().min(n as usize),
    };
    let mut written = Vec::new();
    for (k, rec) in models.iter().take(count).enumerate() {
        let dir = out.join("export").join(k.to_string());
        std::fs::create_dir_all(&dir).failed_in("export")?;
        for format in &cfg.export.formats {
            match format.as_str() {
                "undistorted" => {
                    let images = images.ok_or_else(|| {
                        PipelineError::bad("[export] formats has undistorted, which needs [run] images")
                    })?;
                    write_undistorted(rec, images, &dir.join("undistorted"), &UndistortOptions::default()).map_err(
                        |e| match e {
                            UndistortError::Io { .. } => PipelineError::failed("export", e),
                            _ => PipelineError::bad(format!("[export] undistorted, model {k}: {e}")),
                        },
                    )?;
                }
                "nerfstudio" => {
                    write_nerfstudio(rec, &dir.join("nerfstudio"), images).map_err(|e| match e {
                        NerfstudioError::UnsupportedCamera { .. } => {
                            PipelineError::bad(format!("[export] nerfstudio, model {k}: {e}"))
                        }
                        _ => PipelineError::failed("export", e),
                    })?;
                }
                "ply" => write_points_ply(rec, &dir.join("points3D.ply")).failed_in("export")?,
                other => {
                    return Err(PipelineError::bad(format!(
                        "[export] formats: unknown format \"{other}\"; known formats are {}",
                        gluemap_core::pipeline::config::EXPORT_FORMATS.join(", ")
                    )))
                }
            }
            tracing::info!("export: model {k} as {format} → {}", dir.display());
        }
        written.push(ExportedModel { index: k, formats: cfg.export.formats.clone(), dir });
    }
    Ok(written)
}
