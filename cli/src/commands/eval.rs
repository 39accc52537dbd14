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
fn is_model_dir(dir: &Path) -> bool {
    dir.join("cameras.bin").is_file() || dir.join("cameras.txt").is_file()
}

/// The component folders of a mapper output: the sub-folders named by a non-negative integer
/// (COLMAP's `0`, `1`, …), in numeric order. `Ok(None)` if `dir` has other entries but no such
/// sub-folder (not a mapper output); `Ok(Some(vec![]))` for an empty folder.
fn component_dirs(dir: &Path) -> Result<Option<Vec<PathBuf>>, CliError> {
    let entries = std::fs::read_dir(dir).map_err(|e| CliError::input(anyhow!("--model {}: {e}", dir.display())))?;
    let mut any_entry = false;
    let mut numbered: Vec<(u64, PathBuf)> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| CliError::input(anyhow!("--model {}: {e}", dir.display())))?;
        any_entry = true;
        let path = entry.path();
        if !path.is_dir() {
            continue;
        }
        if let Some(index) = entry.file_name().to_str().and_then(|name| name.parse::<u64>().ok()) {
            numbered.push((index, path));
        }
    }
    if numbered.is_empty() && any_entry {
        return Ok(None);
    }
    numbered.sort();
    Ok(Some(numbered.into_iter().map(|(_, path)| path).collect()))
}

/// The estimate behind `--model`: one model, or every numbered component.
fn read_components(dir: &Path) -> Result<Vec<Reconstruction>, CliError> {
    if !dir.is_dir() || is_model_dir(dir) {
        // read_model reports a missing folder or a broken model.
        return Ok(vec![read_model_arg(dir, "--model")?]);
    }
    match component_dirs(dir)? {
        Some(dirs) => dirs.iter().map(|d| read_model_arg(d, "--model")).collect(),
        None => Err(CliError::input(anyhow!(
            "--model {}: neither a COLMAP model (cameras.bin / cameras.txt) nor a folder of components 0, 1, …",
            dir.display()
        ))),
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn component_folders_are_the_numbered_subfolders_in_numeric_order() {
        let root = std::env::temp_dir().join(format!("gluemap_eval_components_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        assert_eq!(component_dirs(&root).ok(), Some(Some(vec![])));
        for name in ["10", "2", "0", "notes"] {
            std::fs::create_dir_all(root.join(name)).unwrap();
        }
        std::fs::write(root.join("3"), b"a file, not a component").unwrap();
        let dirs = component_dirs(&root).ok().flatten().unwrap_or_default();
        assert_eq!(dirs, vec![root.join("0"), root.join("2"), root.join("10")]);
        std::fs::remove_dir_all(root.join("0")).unwrap();
        std::fs::remove_dir_all(root.join("2")).unwrap();
        std::fs::remove_dir_all(root.join("10")).unwrap();
        assert_eq!(component_dirs(&root).ok(), Some(None));
        assert!(!is_model_dir(&root));
        std::fs::write(root.join("cameras.txt"), b"").unwrap();
        assert!(is_model_dir(&root));
        let _ = std::fs::remove_dir_all(&root);
    }
}
