//! Writes a scene folder:
//!
//! ```text
//! DIR/images/<name>.png   8-bit RGB
//! DIR/depth/<name>.npy    float32 H×W z-depth (model units), 0 = no surface; `<name>` keeps ".png"
//! DIR/masks/<name>.png    8-bit grey, 255 where the pixel centre sees a surface
//! DIR/gt/                 the ground-truth COLMAP model (text: cameras, images, rigs, frames, points3D)
//! DIR/scene.json          the options the scene was built from (kind, size, seed, camera, noise …)
//! ```
//!
//! Every file is written to a temporary name in its folder and renamed into place, so an
//! interrupted run never leaves a half-written file under a final name. A non-empty `DIR` is
//! refused unless `overwrite` is set; then the four sub-folders and `scene.json` are replaced.

use std::fs;
use std::path::{Path, PathBuf};

use gluemap_interop::model::{write_model, ModelFormat};

use crate::npy;
use crate::render::RayTable;
use crate::{SynthError, SynthScene};

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io { path: path.to_path_buf(), source }
}

/// Writes `bytes` to `path` via a temporary file in the same folder and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SynthError> {
    let tmp = tmp_path(path);
    fs::write(&tmp, bytes).map_err(io_err(&tmp))?;
    fs::rename(&tmp, path).map_err(io_err(path))
}

fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".tmp");
    path.with_file_name(name)
}

/// PNG bytes of an 8-bit image with `channels` = 1 (grey) or 3 (RGB).
pub fn encode_png(
    data: &[u8],
    width: usize,
    height: usize,
    channels: usize,
    what: &Path,
) -> Result<Vec<u8>, SynthError> {
    let color = if channels == 1 { image::ExtendedColorType::L8 } else { image::ExtendedColorType::Rgb8 };
    let mut out = Vec::new();
    image::ImageEncoder::write_image(
        // Fast deflate: 3-4x quicker than the default for ~15 % larger files.
        image::codecs::png::PngEncoder::new_with_quality(
            &mut out,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Adaptive,
        ),
        data,
        width as u32,
        height as u32,
        color,
    )
    .map_err(|e| SynthError::BadFile { path: what.to_path_buf(), problem: format!("PNG encoding failed: {e}") })?;
    Ok(out)
}

/// The options as JSON (hand-formatted so that the bytes are stable).
pub fn options_json(scene: &SynthScene) -> String {
    let o = &scene.options;
    format!(
        "{{\n  \"kind\": \"{}\",\n  \"num_images\": {},\n  \"width\": {},\n  \"height\": {},\n  \"seed\": {},\n  \
         \"camera_model\": \"{}\",\n  \"radial_k1\": {},\n  \"noise_sigma\": {},\n  \"blur_sigma\": {},\n  \
         \"exposure_jitter\": {},\n  \"supersample\": {},\n  \"num_symmetries\": {}\n}}\n",
        o.kind,
        o.num_images,
        o.width,
        o.height,
        o.seed,
        o.camera_model,
        o.radial_k1,
        o.noise_sigma,
        o.blur_sigma,
        o.exposure_jitter,
        o.supersample,
        scene.symmetries.len()
    )
}

/// Checks that `dir` may be written (absent, empty, or `overwrite`), then creates the folders.
pub fn prepare_output(dir: &Path, overwrite: bool) -> Result<(), SynthError> {
    if dir.exists() {
        if !dir.is_dir() {
            return Err(SynthError::BadFile { path: dir.to_path_buf(), problem: "exists and is not a folder".into() });
        }
        let non_empty = fs::read_dir(dir).map_err(io_err(dir))?.next().is_some();
        if non_empty && !overwrite {
            return Err(SynthError::OutputNotEmpty { path: dir.to_path_buf() });
        }
        if overwrite {
            for sub in ["images", "depth", "masks", "gt"] {
                let p = dir.join(sub);
                if p.is_dir() {
                    fs::remove_dir_all(&p).map_err(io_err(&p))?;
                }
            }
        }
    }
    for sub in ["images", "depth", "masks"] {
        let p = dir.join(sub);
        fs::create_dir_all(&p).map_err(io_err(&p))?;
    }
    Ok(())
}

/// Renders and writes every image of `scene` into `dir` (see the module docs); `progress` is
/// called after each image with the number done.
pub fn write_scene(
    scene: &SynthScene,
    dir: &Path,
    overwrite: bool,
    progress: &mut dyn FnMut(usize),
) -> Result<(), SynthError> {
    prepare_output(dir, overwrite)?;
    let table = RayTable::new(scene.camera(), scene.options.supersample);
    for (k, image) in scene.reconstruction.images.values().enumerate() {
        let view = scene.render_view(image.image_id, &table)?;
        let (w, h) = (view.width, view.height);
        let img_path = dir.join("images").join(&image.name);
        write_atomic(&img_path, &encode_png(&view.rgb, w, h, 3, &img_path)?)?;
        let mask_path = dir.join("masks").join(&image.name);
        write_atomic(&mask_path, &encode_png(&view.mask(), w, h, 1, &mask_path)?)?;
        let depth_path = dir.join("depth").join(format!("{}.npy", image.name));
        write_atomic(&depth_path, &npy::encode_f32(h, w, &view.depth))?;
        progress(k + 1);
    }
    write_gt(scene, dir)?;
    write_atomic(&dir.join("scene.json"), options_json(scene).as_bytes())
}

/// Writes the GT model to `dir/gt` (text format) via `dir/gt.tmp` and a rename.
pub fn write_gt(scene: &SynthScene, dir: &Path) -> Result<(), SynthError> {
    let tmp = dir.join("gt.tmp");
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
    }
    fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    write_model(&scene.reconstruction, &tmp, ModelFormat::Text)
        .map_err(|e| SynthError::Model { path: tmp.clone(), message: e.to_string() })?;
    let gt = dir.join("gt");
    if gt.exists() {
        fs::remove_dir_all(&gt).map_err(io_err(&gt))?;
    }
    fs::rename(&tmp, &gt).map_err(io_err(&gt))
}

/// The depth map of image `name` in a scene folder.
pub fn read_depth(dir: &Path, name: &str) -> Result<npy::Array2F32, SynthError> {
    npy::read_f32(&dir.join("depth").join(format!("{name}.npy")))
}
