//! Undistortion of a model and its images to PINHOLE cameras — what 3D Gaussian splatting,
//! gsplat and most NeRF code read — following COLMAP's `image_undistorter`
//! (`src/colmap/image/undistortion.cc`, `UndistortCamera`, `UndistortReconstruction`;
//! `warp.cc`, `WarpImageBetweenCameras`) with its default `UndistortCameraOptions`
//! (`blank_pixels = 0`, `min_scale = 0.2`, `max_scale = 2`, no ROI, no `max_image_size`).
//!
//! **Camera** ([`undistort_camera`]): PINHOLE with the distorted camera's focal lengths and
//! principal point and its size. Unless the camera is already (SIMPLE_)PINHOLE, the border
//! pixel centres (`(0.5, y + 0.5)`, `(w − 0.5, y + 0.5)`, `(x + 0.5, 0.5)`, `(x + 0.5, h − 0.5)`)
//! are undistorted into it; per axis, `min_scale = min(c / (c − min_left), (w − 0.5 − c) /
//! (max_right − c))` keeps every distorted pixel, `max_scale = max(c / (c − max_left),
//! (w − 0.5 − c) / (min_right − c))` leaves no blank pixel; the scale is
//! `1 / (min_scale · blank + max_scale · (1 − blank))`, clamped to `[min_scale, max_scale]` of
//! the options; the size becomes `⌊max(1, scale · w)⌋` and the principal point moves with it
//! (`c · w' / w`). Focal lengths are kept.
//!
//! **Image** ([`undistort_image`]): every undistorted pixel centre `(x + 0.5, y + 0.5)` is mapped
//! through the undistorted camera to a ray and through the distorted camera back to a pixel,
//! then sampled bilinearly at that position − 0.5 (COLMAP's pixel convention: the centre of the
//! top-left pixel is (0.5, 0.5)); positions without four neighbours are black.
//!
//! **Model** ([`undistort_reconstruction`]): cameras replaced, every 2D point moved the same way
//! (NaN where it cannot be, as COLMAP), poses and 3D points unchanged.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use gluemap_core::scene::{Camera, CameraId, CameraModelId, Reconstruction};
use image::{DynamicImage, ImageBuffer, Pixel};
use nalgebra::Vector2;
use rayon::prelude::*;

use crate::model::{write_model, ModelError, ModelFormat};
use crate::replace_dir::{replace_dir, Carry};

/// COLMAP's `UndistortCameraOptions` without ROI and `max_image_size`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UndistortOptions {
    /// 0: no blank pixels in the undistorted image; 1: every distorted pixel kept.
    pub blank_pixels: f64,
    pub min_scale: f64,
    pub max_scale: f64,
}

impl Default for UndistortOptions {
    fn default() -> Self {
        Self { blank_pixels: 0.0, min_scale: 0.2, max_scale: 2.0 }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum UndistortError {
    #[error("camera {camera_id}: {model} has more than two focal lengths")]
    UnsupportedCamera { camera_id: CameraId, model: &'static str },
    #[error("{path}: {message}")]
    Image { path: PathBuf, message: String },
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// The PINHOLE camera of a distorted one (module docs).
pub fn undistort_camera(cam: &Camera, options: &UndistortOptions) -> Result<Camera, UndistortError> {
    let f = cam.model.focal_length_idxs();
    let (fx, fy) = match f.len() {
        1 => (cam.params[f[0]], cam.params[f[0]]),
        2 => (cam.params[f[0]], cam.params[f[1]]),
        _ => return Err(UndistortError::UnsupportedCamera { camera_id: cam.camera_id, model: cam.model.name() }),
    };
    let [cx, cy] = cam.principal_point();
    let mut out = Camera::new(cam.camera_id, CameraModelId::Pinhole, fx, cam.width, cam.height);
    out.params = vec![fx, fy, cx, cy];
    out.has_prior_focal_length = cam.has_prior_focal_length;
    if matches!(cam.model, CameraModelId::SimplePinhole | CameraModelId::Pinhole) {
        return Ok(out);
    }
    let (w, h) = (cam.width as f64, cam.height as f64);
    let undistorted = |x: f64, y: f64| -> Option<Vector2<f64>> {
        let n = cam.cam_from_img(&Vector2::new(x, y)).ok()?;
        out.img_from_cam(&n.push(1.0))
    };
    let (mut left_min, mut left_max, mut right_min, mut right_max) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for y in 0..cam.height {
        let y = y as f64 + 0.5;
        if let Some(p) = undistorted(0.5, y) {
            left_min = left_min.min(p.x);
            left_max = left_max.max(p.x);
        }
        if let Some(p) = undistorted(w - 0.5, y) {
            right_min = right_min.min(p.x);
            right_max = right_max.max(p.x);
        }
    }
    let (mut top_min, mut top_max, mut bottom_min, mut bottom_max) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for x in 0..cam.width {
        let x = x as f64 + 0.5;
        if let Some(p) = undistorted(x, 0.5) {
            top_min = top_min.min(p.y);
            top_max = top_max.max(p.y);
        }
        if let Some(p) = undistorted(x, h - 0.5) {
            bottom_min = bottom_min.min(p.y);
            bottom_max = bottom_max.max(p.y);
        }
    }
    let min_scale_x = (cx / (cx - left_min)).min((w - 0.5 - cx) / (right_max - cx));
    let min_scale_y = (cy / (cy - top_min)).min((h - 0.5 - cy) / (bottom_max - cy));
    let max_scale_x = (cx / (cx - left_max)).max((w - 0.5 - cx) / (right_min - cx));
    let max_scale_y = (cy / (cy - top_max)).max((h - 0.5 - cy) / (bottom_min - cy));
    let b = options.blank_pixels;
    let scale_x = (1.0 / (min_scale_x * b + max_scale_x * (1.0 - b))).clamp(options.min_scale, options.max_scale);
    let scale_y = (1.0 / (min_scale_y * b + max_scale_y * (1.0 - b))).clamp(options.min_scale, options.max_scale);
    // COLMAP: static_cast<size_t>(std::max(1.0, scale * size)), i.e. truncation.
    out.width = (scale_x * w).max(1.0) as u64;
    out.height = (scale_y * h).max(1.0) as u64;
    out.params[2] = cx * out.width as f64 / w;
    out.params[3] = cy * out.height as f64 / h;
    Ok(out)
}

/// The model with undistorted cameras and 2D points (module docs).
pub fn undistort_reconstruction(
    rec: &Reconstruction,
    options: &UndistortOptions,
) -> Result<Reconstruction, UndistortError> {
    let mut out = rec.clone();
    let mut undistorted: BTreeMap<CameraId, Camera> = BTreeMap::new();
    for (id, cam) in &rec.cameras {
        undistorted.insert(*id, undistort_camera(cam, options)?);
    }
    for image in out.images.values_mut() {
        let (Some(d), Some(u)) = (rec.cameras.get(&image.camera_id), undistorted.get(&image.camera_id)) else {
            continue;
        };
        for p in image.points2d.iter_mut() {
            p.xy = d
                .cam_from_img(&p.xy)
                .ok()
                .and_then(|n| u.img_from_cam(&n.push(1.0)))
                .unwrap_or(Vector2::new(f64::NAN, f64::NAN));
        }
    }
    out.cameras = undistorted;
    Ok(out)
}

/// Bilinear sample at pixel-index coordinates (`(0, 0)` = centre of the top-left pixel); None
/// without four neighbours.
fn sample<P: Pixel<Subpixel = u8>>(img: &ImageBuffer<P, Vec<u8>>, x: f64, y: f64) -> Option<P> {
    let (x0, y0) = (x.floor(), y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= img.width() as f64 || y0 + 1.0 >= img.height() as f64 {
        return None;
    }
    let (dx, dy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as u32, y0 as u32);
    let (p00, p10, p01, p11) =
        (img.get_pixel(x0, y0), img.get_pixel(x0 + 1, y0), img.get_pixel(x0, y0 + 1), img.get_pixel(x0 + 1, y0 + 1));
    let mut out = *p00;
    for (c, v) in out.channels_mut().iter_mut().enumerate() {
        let top = p00.channels()[c] as f64 * (1.0 - dx) + p10.channels()[c] as f64 * dx;
        let bottom = p01.channels()[c] as f64 * (1.0 - dx) + p11.channels()[c] as f64 * dx;
        *v = (top * (1.0 - dy) + bottom * dy).round().clamp(0.0, 255.0) as u8;
    }
    Some(out)
}

fn warp<P: Pixel<Subpixel = u8> + Send + Sync>(
    src: &ImageBuffer<P, Vec<u8>>,
    distorted: &Camera,
    undistorted: &Camera,
) -> ImageBuffer<P, Vec<u8>> {
    let (w, h) = (undistorted.width as u32, undistorted.height as u32);
    let channels = P::CHANNEL_COUNT as usize;
    let mut data = vec![0u8; w as usize * h as usize * channels];
    data.par_chunks_mut(w as usize * channels).enumerate().for_each(|(y, row)| {
        for x in 0..w as usize {
            let xy = Vector2::new(x as f64 + 0.5, y as f64 + 0.5);
            let Ok(n) = undistorted.cam_from_img(&xy) else { continue };
            let Some(s) = distorted.img_from_cam(&n.push(1.0)) else { continue };
            if let Some(p) = sample(src, s.x - 0.5, s.y - 0.5) {
                row[x * channels..(x + 1) * channels].copy_from_slice(p.channels());
            }
        }
    });
    ImageBuffer::from_raw(w, h, data).expect("sized buffer")
}

/// The undistorted image of `img` (taken with `distorted`) for the camera `undistorted`.
pub fn undistort_image(img: &DynamicImage, distorted: &Camera, undistorted: &Camera) -> DynamicImage {
    match img {
        DynamicImage::ImageLuma8(g) => DynamicImage::ImageLuma8(warp(g, distorted, undistorted)),
        DynamicImage::ImageRgba8(c) => DynamicImage::ImageRgba8(warp(c, distorted, undistorted)),
        other => DynamicImage::ImageRgb8(warp(&other.to_rgb8(), distorted, undistorted)),
    }
}

/// Writes `<out>/images/<name>` (undistorted, same file names and formats) and `<out>/sparse/`
/// (the undistorted model, COLMAP binary) for the registered images, COLMAP's
/// `image_undistorter --output_type COLMAP` layout without the dense-stereo config files. `out`
/// is written beside and swapped in whole ([`replace_dir`], other entries of `out` carried
/// over): an error leaves the old images and model, never new images beside an old model.
/// Returns the undistorted model.
pub fn write_undistorted(
    rec: &Reconstruction,
    images: &Path,
    out: &Path,
    options: &UndistortOptions,
) -> Result<Reconstruction, UndistortError> {
    let undistorted = undistort_reconstruction(rec, options)?;
    let io = |path: &Path, error: std::io::Error| UndistortError::Io { path: path.to_path_buf(), error };
    let ids = rec.registered_image_ids();
    replace_dir(out, Carry::OtherEntries, io, |out_tmp| {
        let dir = &out_tmp.join("images");
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        ids.par_iter().try_for_each(|id| {
            let image = &rec.images[id];
            let src = images.join(&image.name);
            let img =
                image::open(&src).map_err(|e| UndistortError::Image { path: src.clone(), message: e.to_string() })?;
            let cam = &rec.cameras[&image.camera_id];
            if (img.width() as u64, img.height() as u64) != (cam.width, cam.height) {
                return Err(UndistortError::Image {
                    path: src,
                    message: format!(
                        "{}×{} pixels, camera {} is {}×{}",
                        img.width(),
                        img.height(),
                        cam.camera_id,
                        cam.width,
                        cam.height
                    ),
                });
            }
            let dst = dir.join(&image.name);
            if let Some(parent) = dst.parent() {
                std::fs::create_dir_all(parent).map_err(|e| io(parent, e))?;
            }
            undistort_image(&img, cam, &undistorted.cameras[&image.camera_id])
                .save(&dst)
                .map_err(|e| UndistortError::Image { path: dst.clone(), message: e.to_string() })
        })?;
        write_model(&undistorted, &out_tmp.join("sparse"), ModelFormat::Binary).map_err(UndistortError::from)
    })?;
    Ok(undistorted)
}

#[cfg(test)]
mod tests {
    use super::*;
    use gluemap_core::scene::{Image, Point2D, Point3D, Rigid3, TrackElement};
    use nalgebra::{UnitQuaternion, Vector3};

    fn camera(model: CameraModelId) -> Camera {
        let mut cam = Camera::new(1, model, 250.0, 320, 240);
        match model {
            CameraModelId::SimpleRadial => cam.params[3] = -0.12,
            CameraModelId::OpenCv => cam.params[4..8].copy_from_slice(&[0.08, -0.02, 0.002, -0.001]),
            _ => {}
        }
        cam.params[cam.model.principal_point_idxs()[0]] = 163.0;
        cam
    }

    /// 3D points on a grid in front of the camera at the origin, well inside the image.
    fn points() -> Vec<Vector3<f64>> {
        let mut v = Vec::new();
        for i in -3..=3 {
            for j in -2..=2 {
                v.push(Vector3::new(0.11 * i as f64, 0.1 * j as f64, 1.0 + 0.05 * (i + j) as f64));
            }
        }
        v
    }

    /// A distorted image of Gaussian dots (σ = 1.2 px) at the points' distorted projections.
    fn dots(cam: &Camera, pts: &[Vector3<f64>]) -> DynamicImage {
        let centers: Vec<Vector2<f64>> = pts.iter().map(|x| cam.img_from_cam(x).unwrap()).collect();
        let img = image::GrayImage::from_fn(cam.width as u32, cam.height as u32, |x, y| {
            let p = Vector2::new(x as f64 + 0.5, y as f64 + 0.5);
            let v: f64 = centers.iter().map(|c| (-(p - c).norm_squared() / (2.0 * 1.44)).exp()).sum();
            image::Luma([(255.0 * v).round().min(255.0) as u8])
        });
        DynamicImage::ImageLuma8(img)
    }

    /// Intensity-weighted centroid (COLMAP pixel convention) in a 9 × 9 window around `at`.
    fn centroid(img: &image::GrayImage, at: Vector2<f64>) -> Vector2<f64> {
        let (cx, cy) = (at.x.floor() as i64, at.y.floor() as i64);
        let (mut sw, mut s) = (0.0, Vector2::zeros());
        for y in cy - 4..=cy + 4 {
            for x in cx - 4..=cx + 4 {
                let w = img.get_pixel(x as u32, y as u32).0[0] as f64;
                sw += w;
                s += Vector2::new(x as f64 + 0.5, y as f64 + 0.5) * w;
            }
        }
        s / sw
    }

    #[test]
    fn dots_land_where_the_pinhole_camera_projects_them() {
        for model in [CameraModelId::SimpleRadial, CameraModelId::OpenCv] {
            let cam = camera(model);
            let und = undistort_camera(&cam, &UndistortOptions::default()).unwrap();
            assert_eq!(und.model, CameraModelId::Pinhole);
            assert_eq!(und.params[0], 250.0);
            let pts = points();
            let out = undistort_image(&dots(&cam, &pts), &cam, &und).to_luma8();
            assert_eq!((out.width() as u64, out.height() as u64), (und.width, und.height));
            let mut worst: f64 = 0.0;
            for x in &pts {
                let expected = und.img_from_cam(x).unwrap();
                worst = worst.max((centroid(&out, expected) - expected).norm());
            }
            assert!(worst < 0.1, "{model:?}: worst dot {worst:.3} px off");
        }
    }

    #[test]
    fn camera_sizes_follow_colmaps_rules() {
        let o = UndistortOptions::default();
        // Undistorted cameras keep their size and become PINHOLE.
        let pin = undistort_camera(&camera(CameraModelId::SimplePinhole), &o).unwrap();
        assert_eq!((pin.width, pin.height, pin.params.clone()), (320, 240, vec![250.0, 250.0, 163.0, 120.0]));
        // Barrel distortion (k < 0) spreads the image when undistorted; the principal point moves
        // with the size.
        let cam = camera(CameraModelId::SimpleRadial);
        let und = undistort_camera(&cam, &o).unwrap();
        assert!(und.width > 320 && und.height > 240, "{}×{}", und.width, und.height);
        assert!((und.params[2] - 163.0 * und.width as f64 / 320.0).abs() < 1e-12);
        // Keeping every pixel (blank_pixels = 1) gives a larger one.
        let all = undistort_camera(&cam, &UndistortOptions { blank_pixels: 1.0, ..o }).unwrap();
        assert!(all.width > und.width && all.height > und.height);
        // Every undistorted pixel centre of the no-blank image maps inside the distorted image.
        for (x, y) in [(0.5, 0.5), (und.width as f64 - 0.5, und.height as f64 - 0.5), (0.5, und.height as f64 / 2.0)] {
            let n = und.cam_from_img(&Vector2::new(x, y)).unwrap();
            let p = cam.img_from_cam(&n.push(1.0)).unwrap();
            assert!(p.x >= -0.01 && p.y >= -0.01 && p.x <= 320.01 && p.y <= 240.01, "({x}, {y}) → {p:?}");
        }
    }

    #[test]
    fn model_points_move_with_the_images_and_files_are_written() {
        let cam = camera(CameraModelId::OpenCv);
        let pts = points();
        let mut rec = Reconstruction::new();
        rec.cameras.insert(1, cam.clone());
        let points2d: Vec<Point2D> = pts
            .iter()
            .enumerate()
            .map(|(k, x)| Point2D { xy: cam.img_from_cam(x).unwrap(), point3d_id: Some(k as u64 + 1) })
            .collect();
        let image = Image { image_id: 1, name: "sub/dots.png".into(), camera_id: 1, frame_id: 0, points2d };
        rec.add_image_with_trivial_frame(
            image,
            Some(Rigid3 { rotation: UnitQuaternion::identity(), translation: Vector3::zeros() }),
        );
        for (k, x) in pts.iter().enumerate() {
            let track = vec![TrackElement { image_id: 1, point2d_idx: k as u32 }];
            rec.points3d.insert(k as u64 + 1, Point3D { xyz: *x, color: [255; 3], error: 0.0, track });
        }
        let und = undistort_reconstruction(&rec, &UndistortOptions::default()).unwrap();
        let ucam = &und.cameras[&1];
        for (p, x) in und.images[&1].points2d.iter().zip(&pts) {
            let e = (p.xy - ucam.img_from_cam(x).unwrap()).norm();
            assert!(e < 1e-6, "{e}");
        }

        let dir = tempfile::tempdir().unwrap();
        let images = dir.path().join("in");
        std::fs::create_dir_all(images.join("sub")).unwrap();
        dots(&cam, &pts).save(images.join("sub/dots.png")).unwrap();
        let out = dir.path().join("out");
        write_undistorted(&rec, &images, &out, &UndistortOptions::default()).unwrap();
        let written = image::open(out.join("images/sub/dots.png")).unwrap();
        assert_eq!((written.width() as u64, written.height() as u64), (ucam.width, ucam.height));
        let back = crate::model::read_model(&out.join("sparse")).unwrap();
        assert_eq!(back.cameras[&1], *ucam);
        // A wrong image size is an error and leaves no images folder behind.
        image::GrayImage::new(10, 10).save(images.join("sub/dots.png")).unwrap();
        let out2 = dir.path().join("out2");
        let err = write_undistorted(&rec, &images, &out2, &UndistortOptions::default()).unwrap_err().to_string();
        assert!(err.contains("10×10 pixels"), "{err}");
        assert!(!out2.join("images").exists() && !out2.join("sparse").exists());
        // A failed export over an earlier one leaves the earlier images and model, and the
        // user's own files in the folder survive a successful one.
        std::fs::write(out.join("notes.txt"), "mine").unwrap();
        assert!(write_undistorted(&rec, &images, &out, &UndistortOptions::default()).is_err());
        let kept = image::open(out.join("images/sub/dots.png")).unwrap();
        assert_eq!((kept.width() as u64, kept.height() as u64), (ucam.width, ucam.height));
        assert_eq!(crate::model::read_model(&out.join("sparse")).unwrap().cameras[&1], *ucam);
        dots(&cam, &pts).save(images.join("sub/dots.png")).unwrap();
        write_undistorted(&rec, &images, &out, &UndistortOptions::default()).unwrap();
        assert_eq!(std::fs::read_to_string(out.join("notes.txt")).unwrap(), "mine");
        let mut names: Vec<_> =
            std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        names.sort();
        assert_eq!(names, ["in", "out"], "no temporary folders left, out2 never created");
    }
}
