//! `gluemap merge-stars`: global motion averaging of local star reconstructions, and the
//! star-set simulator (docs/merge-stars.md).
//!
//! ```text
//! gluemap merge-stars --stars STARS_DIR --output MODEL [--output-type bin|txt] ...
//! gluemap merge-stars --simulate-from GT_MODEL --out STARS_DIR [--rotation-noise-deg 1]
//!     [--direction-noise-deg 2] [--outlier-stars 0.1] [--seed 1] ...
//! ```
//!
//! A thin wrapper: the algorithms are `gluemap_core::estimators` (in-memory), the file formats
//! (star sets: a folder of COLMAP models plus `stars.toml`; merged models `MODEL/0`, `MODEL/1`,
//! … largest first, with `MODEL/merge_report.json`) are `gluemap_pipeline::star_files`. This
//! file turns the arguments into their options and the errors into exit codes (2 for bad usage
//! or input, 1 for failures).

use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};

use gluemap_core::estimators::intrinsics_averaging::IntrinsicsMode;
use gluemap_core::estimators::motion_averaging::{merge_stars, BaselineFrame, MergeOptions};
use gluemap_core::estimators::similarity_averaging::Formulation;
use gluemap_core::estimators::star_simulation::StarSimulationOptions;
use gluemap_interop::model::ModelFormat;
use gluemap_pipeline::star_files::{self, ReadStarSetOptions};

use crate::commands::features::pipeline_error;
use crate::exit::{CliError, InputContext};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum OutputType {
    Bin,
    Txt,
}

#[derive(Args, Debug)]
pub struct MergeStarsArgs {
    /// Folder of star reconstructions with a stars.toml (docs/merge-stars.md).
    #[arg(long, value_name = "DIR", required_unless_present = "simulate_from", conflicts_with = "simulate_from")]
    pub stars: Option<PathBuf>,
    /// Output folder: one COLMAP model per component in OUTPUT/0, OUTPUT/1, … (largest first),
    /// plus OUTPUT/merge_report.json.
    #[arg(long, value_name = "DIR", required_unless_present = "simulate_from")]
    pub output: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "bin")]
    pub output_type: OutputType,
    /// How images are grouped into physical cameras: shared (one per image size), per-folder, per-image.
    #[arg(long, default_value = "shared")]
    pub intrinsics_mode: String,
    /// Similarity averaging objective: scaled (paper eq. 9) or convex (supplementary eq. 11).
    #[arg(long, default_value = "scaled")]
    pub formulation: String,
    /// Where the star scales start: unit (default) or tree (the paper's maximum spanning tree).
    #[arg(long, default_value = "unit")]
    pub star_scale_init: String,
    /// Rotation of a star's baselines into the world: star-mean (default) or member (reference).
    #[arg(long, default_value = "star-mean")]
    pub baseline_frame: String,
    /// Drop pairs whose two stars disagree by > 10° rotation or > 30° translation direction (reference §9).
    #[arg(long)]
    pub two_way_check: bool,
    /// Rotation-averaging outlier threshold (degrees).
    #[arg(long, default_value_t = 5.0)]
    pub max_rotation_error_deg: f64,
    /// Components with fewer images are not written (they are listed in the report).
    #[arg(long, default_value_t = 3)]
    pub min_component_size: usize,
    /// A COLMAP model with known intrinsics: a physical camera any of whose images is in it (by
    /// name) takes that image's camera there and is not averaged.
    #[arg(long, value_name = "MODEL")]
    pub known_intrinsics: Option<PathBuf>,
    /// Mark known intrinsics as refinable by later stages (they are still not averaged).
    #[arg(long, requires = "known_intrinsics")]
    pub refine_intrinsics: bool,

    /// Simulate a star set from this ground-truth COLMAP model instead of merging.
    #[arg(long, value_name = "GT_MODEL")]
    pub simulate_from: Option<PathBuf>,
    /// Where the simulated star set is written (with --simulate-from).
    #[arg(long, value_name = "DIR", requires = "simulate_from")]
    pub out: Option<PathBuf>,
    /// Neighbours per star (the paper's cap).
    #[arg(long, default_value_t = 25)]
    pub neighbors: usize,
    #[arg(long, default_value_t = 1.0)]
    pub rotation_noise_deg: f64,
    #[arg(long, default_value_t = 2.0)]
    pub direction_noise_deg: f64,
    /// Relative noise on each member's baseline length.
    #[arg(long, default_value_t = 0.0)]
    pub baseline_noise: f64,
    /// Relative noise on each focal length sample.
    #[arg(long, default_value_t = 0.0)]
    pub focal_noise: f64,
    /// Fraction of stars whose members get random poses.
    #[arg(long, default_value_t = 0.1)]
    pub outlier_stars: f64,
    /// Fraction of stars in which two members exchange their poses (Doppelganger-like).
    #[arg(long, default_value_t = 0.0)]
    pub swapped_members: f64,
    /// Per-star scales are log-uniform in [scale-min, scale-max].
    #[arg(long, default_value_t = 0.1)]
    pub scale_min: f64,
    #[arg(long, default_value_t = 10.0)]
    pub scale_max: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// The merge options of the arguments (usage errors name the flag).
fn merge_options(args: &MergeStarsArgs) -> Result<MergeOptions, CliError> {
    let mut options = MergeOptions::default();
    options.similarity.formulation = match args.formulation.as_str() {
        "scaled" => Formulation::Scaled,
        "convex" => Formulation::Convex,
        other => return Err(CliError::usage(&format!("unknown --formulation '{other}' (scaled, convex)"))),
    };
    options.similarity.initialization =
        args.star_scale_init.parse().map_err(|e: String| CliError::usage(&format!("--star-scale-init: {e}")))?;
    options.baseline_frame = match args.baseline_frame.as_str() {
        "star-mean" => BaselineFrame::StarMean,
        "member" => BaselineFrame::Member,
        other => return Err(CliError::usage(&format!("unknown --baseline-frame '{other}' (star-mean, member)"))),
    };
    if args.two_way_check {
        options.two_way_check_deg = Some((10.0, 30.0));
    }
    if args.max_rotation_error_deg.is_nan() || args.max_rotation_error_deg <= 0.0 {
        return Err(CliError::usage("--max-rotation-error-deg must be > 0"));
    }
    options.rotation.max_rotation_error_deg = args.max_rotation_error_deg;
    options.min_component_size = args.min_component_size.max(1);
    options.refine_known = args.refine_intrinsics;
    Ok(options)
}

/// The simulation options of the arguments (usage errors name the flag).
fn simulation_options(args: &MergeStarsArgs) -> Result<StarSimulationOptions, CliError> {
    for (name, v) in [
        ("--rotation-noise-deg", args.rotation_noise_deg),
        ("--direction-noise-deg", args.direction_noise_deg),
        ("--baseline-noise", args.baseline_noise),
        ("--focal-noise", args.focal_noise),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(CliError::usage(&format!("{name} must be a finite number ≥ 0")));
        }
    }
    for (name, v) in [("--outlier-stars", args.outlier_stars), ("--swapped-members", args.swapped_members)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(CliError::usage(&format!("{name} must be in [0, 1]")));
        }
    }
    Ok(StarSimulationOptions {
        max_neighbors: args.neighbors,
        rotation_noise_deg: args.rotation_noise_deg,
        direction_noise_deg: args.direction_noise_deg,
        baseline_noise_rel: args.baseline_noise,
        focal_noise_rel: args.focal_noise,
        scale_range: (args.scale_min, args.scale_max),
        outlier_star_fraction: args.outlier_stars,
        swapped_member_fraction: args.swapped_members,
        seed: args.seed,
        ..Default::default()
    })
}

pub fn run(args: MergeStarsArgs) -> Result<(), CliError> {
    if let Some(gt_dir) = &args.simulate_from {
        let out = args.out.as_ref().ok_or_else(|| CliError::usage("--simulate-from needs --out STARS_DIR"))?;
        return simulate(&args, gt_dir, out);
    }
    let stars_dir = args.stars.as_ref().ok_or_else(|| CliError::usage("give --stars DIR (or --simulate-from)"))?;
    let output = args.output.as_ref().ok_or_else(|| CliError::usage("--stars needs --output MODEL"))?;
    let intrinsics_mode: IntrinsicsMode = args.intrinsics_mode.parse().map_err(|e: String| CliError::usage(&e))?;
    let mut options = merge_options(&args)?;

    let (mut set, names) =
        star_files::read_star_set(stars_dir, &ReadStarSetOptions { intrinsics_mode }).map_err(pipeline_error)?;
    if let Some(dir) = &args.known_intrinsics {
        options.known_cameras = star_files::read_known_intrinsics(&mut set, dir)
            .map_err(|e| CliError::input(anyhow::anyhow!("--known-intrinsics {e}")))?;
        tracing::info!("{} camera(s) with known intrinsics from {}", options.known_cameras.len(), dir.display());
    }
    tracing::info!("read {} stars over {} images from {}", set.stars.len(), set.images.len(), stars_dir.display());
    let result = merge_stars(&set, &options).bad_input()?;
    let format = match args.output_type {
        OutputType::Bin => ModelFormat::Binary,
        OutputType::Txt => ModelFormat::Text,
    };
    star_files::write_merge_result(output, format, &set, &names, &options, &result).map_err(pipeline_error)?;
    let s = &result.stats;
    println!(
        "merged {} stars ({} edges) into {} model(s) in {}: {}; {} image(s) dropped; rotation averaging {:.2} s ({} outlier edges), similarity averaging {:.2} s ({} outlier edges, {} gated by triangulation angle)",
        s.num_stars,
        s.num_edges,
        result.components.len(),
        output.display(),
        result.components.iter().map(|c| c.reconstruction.images.len().to_string()).collect::<Vec<_>>().join(" + "),
        result.dropped_images.len(),
        s.rotation_seconds,
        s.rotation_outliers,
        s.similarity_seconds,
        s.similarity_outliers,
        s.triangulation_gated,
    );
    for (id, reason) in &result.dropped_images {
        println!("  dropped {}: {}", set.images[id].name, reason.describe());
    }
    Ok(())
}

fn simulate(args: &MergeStarsArgs, gt_dir: &Path, out: &Path) -> Result<(), CliError> {
    let options = simulation_options(args)?;
    let sim = star_files::simulate_star_set(gt_dir, out, &options).map_err(pipeline_error)?;
    println!(
        "wrote {} stars over {} images to {} ({} outlier stars, {} swapped pairs)",
        sim.stars.stars.len(),
        sim.stars.images.len(),
        out.display(),
        sim.outlier_stars.len(),
        sim.swapped.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use gluemap_core::estimators::star_simulation::ring_scene;
    use gluemap_interop::model::{read_model, write_model};
    use star_files::{MANIFEST, MERGE_REPORT};

    fn args() -> MergeStarsArgs {
        MergeStarsArgs {
            stars: None,
            output: None,
            output_type: OutputType::Bin,
            intrinsics_mode: "shared".into(),
            formulation: "scaled".into(),
            star_scale_init: "unit".into(),
            baseline_frame: "star-mean".into(),
            two_way_check: false,
            max_rotation_error_deg: 5.0,
            min_component_size: 3,
            known_intrinsics: None,
            refine_intrinsics: false,
            simulate_from: None,
            out: None,
            neighbors: 8,
            rotation_noise_deg: 0.0,
            direction_noise_deg: 0.0,
            baseline_noise: 0.0,
            focal_noise: 0.05,
            outlier_stars: 0.0,
            swapped_members: 0.0,
            scale_min: 0.1,
            scale_max: 10.0,
            seed: 1,
        }
    }

    /// The arguments reach the library: simulate, merge, known intrinsics with --refine-intrinsics.
    #[test]
    fn simulate_then_merge_through_the_command() {
        let tmp = tempfile::tempdir().unwrap();
        let gt = ring_scene(30, 5);
        let gt_dir = tmp.path().join("gt");
        write_model(&gt, &gt_dir, ModelFormat::Binary).unwrap();
        let stars_dir = tmp.path().join("stars");
        let mut a = args();
        a.simulate_from = Some(gt_dir.clone());
        a.out = Some(stars_dir.clone());
        run(a).unwrap_or_else(|e| panic!("{e}"));
        assert!(stars_dir.join(MANIFEST).is_file() && stars_dir.join("star_00000").is_dir());

        let out = tmp.path().join("model");
        let mut known = gt.clone();
        known.cameras.get_mut(&1).unwrap().params[0] = 1234.0;
        let known_dir = tmp.path().join("known");
        write_model(&known, &known_dir, ModelFormat::Text).unwrap();
        let mut a = args();
        a.stars = Some(stars_dir);
        a.output = Some(out.clone());
        a.output_type = OutputType::Txt;
        a.known_intrinsics = Some(known_dir);
        a.refine_intrinsics = true;
        run(a).unwrap_or_else(|e| panic!("{e}"));
        let est = read_model(&out.join("0")).unwrap();
        assert_eq!(est.images.len(), 30);
        assert_eq!(est.cameras.values().next().unwrap().params[0], 1234.0);
        assert!(out.join("0").join("cameras.txt").is_file());
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(MERGE_REPORT)).unwrap()).unwrap();
        assert_eq!(json["known_intrinsics"], serde_json::json!({ "camera_ids": [1], "refinable": true }));
    }

    #[test]
    fn bad_arguments_and_inputs_have_their_exit_codes() {
        let tmp = tempfile::tempdir().unwrap();
        let mut a = args();
        a.stars = Some(tmp.path().to_path_buf());
        a.output = Some(tmp.path().join("out"));
        a.formulation = "nope".into();
        assert_eq!(run(a).unwrap_err().code(), 2);
        let mut a = args();
        a.stars = Some(tmp.path().to_path_buf());
        a.output = Some(tmp.path().join("out"));
        a.star_scale_init = "mst".into();
        let e = run(a).unwrap_err();
        assert!(e.code() == 2 && e.to_string().contains("--star-scale-init"), "{e}");
        assert!(!tmp.path().join("out").exists());
        let mut a = args();
        a.stars = Some(tmp.path().to_path_buf());
        a.output = Some(tmp.path().join("out"));
        let e = run(a).unwrap_err();
        assert!(e.code() == 2 && e.to_string().contains("stars.toml"), "{e}");
        let mut a = args();
        a.simulate_from = Some(tmp.path().join("gt"));
        a.out = Some(tmp.path().join("stars"));
        a.outlier_stars = 2.0;
        let e = run(a).unwrap_err();
        assert!(e.code() == 2 && e.to_string().contains("--outlier-stars"), "{e}");
        let mut a = args();
        a.simulate_from = Some(tmp.path().join("gt"));
        a.out = Some(tmp.path().join("stars"));
        let e = run(a).unwrap_err();
        assert!(e.code() == 2 && e.to_string().contains("gt"), "{e}");
    }
}
