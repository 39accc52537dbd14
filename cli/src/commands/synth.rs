//! `gluemap synth --scene KIND --out DIR`: render a synthetic scene with exact ground truth
//! (images, z-depth maps, masks, GT COLMAP model; see the `gluemap-synth` crate and docs/synth.md).
//!
//! Exit codes: 2 for bad arguments (unknown kind, bad size, option out of range) and for a
//! non-empty output folder without `--overwrite`; 1 if writing fails.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use gluemap_core::scene::CameraModelId;
use gluemap_synth::{build_scene, writer, SceneKind, SceneOptions, SynthError};

use crate::exit::{CliError, InputContext};

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Scene kind: turntable, courtyard, room, apartment, street or forward.
    #[arg(long, value_name = "KIND")]
    scene: String,
    /// Output folder (created; must be empty unless --overwrite).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Number of images (default: the kind's own, e.g. 24 for turntable).
    #[arg(long, value_name = "N")]
    images: Option<usize>,
    /// Image size in pixels.
    #[arg(long, value_name = "WxH", default_value = "640x480")]
    size: String,
    /// Seed of every random choice; the same seed gives byte-identical files.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Camera model: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL or OPENCV.
    #[arg(long, value_name = "MODEL", default_value = "PINHOLE")]
    camera_model: String,
    /// Radial distortion k1 of the distorted models (RADIAL/OPENCV also use k2 = -k1/4).
    #[arg(long, default_value_t = -0.08, allow_hyphen_values = true)]
    radial_k1: f64,
    /// Gaussian image noise, standard deviation in 8-bit grey levels.
    #[arg(long, value_name = "SIGMA", default_value_t = 0.0)]
    noise: f64,
    /// Gaussian blur, standard deviation in pixels.
    #[arg(long, value_name = "SIGMA", default_value_t = 0.0)]
    blur: f64,
    /// Per-image exposure change: each image is scaled by exp(x * N(0, 1)).
    #[arg(long, value_name = "X", default_value_t = 0.0)]
    exposure_jitter: f64,
    /// Supersampling factor (s x s rays per pixel).
    #[arg(long, default_value_t = 2)]
    supersample: u32,
    /// Replace the scene files of a non-empty output folder.
    #[arg(long)]
    overwrite: bool,
}

/// Parses `WxH` (e.g. `640x480`).
fn parse_size(s: &str) -> Result<(u32, u32), CliError> {
    let bad = || CliError::input(anyhow::anyhow!("--size '{s}' is not WIDTHxHEIGHT, e.g. 640x480"));
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    Ok((w.trim().parse().map_err(|_| bad())?, h.trim().parse().map_err(|_| bad())?))
}

pub fn run(args: SynthArgs) -> Result<(), CliError> {
    let kind: SceneKind = args.scene.parse().bad_input()?;
    let (width, height) = parse_size(&args.size)?;
    let camera_model: CameraModelId = args.camera_model.parse().bad_input()?;
    let opts = SceneOptions {
        num_images: args.images.unwrap_or(kind.default_num_images()),
        width,
        height,
        seed: args.seed,
        camera_model,
        radial_k1: args.radial_k1,
        noise_sigma: args.noise,
        blur_sigma: args.blur,
        exposure_jitter: args.exposure_jitter,
        supersample: args.supersample,
        ..SceneOptions::new(kind)
    };
    let scene = build_scene(&opts).bad_input()?;
    let start = Instant::now();
    let progress = indicatif::ProgressBar::new(opts.num_images as u64);
    progress.set_style(
        indicatif::ProgressStyle::with_template("synth {bar:30} {pos}/{len} images, {elapsed} (eta {eta})")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let result = writer::write_scene(&scene, &args.out, args.overwrite, &mut |done| progress.set_position(done as u64));
    progress.finish_and_clear();
    match result {
        Ok(()) => {}
        Err(e @ (SynthError::OutputNotEmpty { .. } | SynthError::BadOption { .. } | SynthError::BadFile { .. })) => {
            return Err(CliError::input(e))
        }
        Err(e) => return Err(CliError::failure(e)),
    }
    let secs = start.elapsed().as_secs_f64();
    tracing::info!(
        "{kind}: {} images of {width}x{height} written to {} in {secs:.2} s ({:.3} s per image), {} primitives, {} symmetries",
        opts.num_images,
        args.out.display(),
        secs / opts.num_images as f64,
        scene.geometry.primitives.len(),
        scene.symmetries.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_or_fail_clearly() {
        assert_eq!(parse_size("640x480").ok(), Some((640, 480)));
        assert_eq!(parse_size("160X120").ok(), Some((160, 120)));
        for bad in ["640", "x480", "640x", "axb", "-1x5"] {
            let e = parse_size(bad).err().unwrap();
            assert_eq!(e.code(), 2);
        }
    }
}
