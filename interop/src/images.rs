//! Image files → [`GrayImage`] for feature extraction, the way COLMAP 4.2 reads them
//! (`colmap::Bitmap::Read(path, as_rgb = false)` + `Bitmap::CloneAsGrey`), plus the EXIF values
//! COLMAP's `ImageReader` uses (`Bitmap::ExifFocalLength`, `Bitmap::ExifOrientation`).
//!
//! # Grey values
//! * 8-bit grey: the stored value `v`, as `v / 255` (COLMAP's SIFT divides the 8-bit bitmap by 255).
//! * 8-bit RGB / RGBA: alpha is dropped (not premultiplied: COLMAP opens files with
//!   `oiio:UnassociatedAlpha = 1`), then `g = round(0.2126 R + 0.7152 G + 0.0722 B)` computed in
//!   `f32` and rounded half away from zero to 8 bits, exactly `Bitmap::CloneAsGrey`; then `g / 255`.
//!   Grey + alpha drops alpha. Palette images are expanded to RGB first.
//! * 16-bit images: **full precision**, `v / 65535` (for RGB the same Rec. 709 weights on the
//!   normalised values, no rounding). This is a documented deviation: COLMAP asks OpenImageIO
//!   for `UINT8` and so quantises 16-bit files to 8 bits before SIFT.
//! * Float images (TIFF): the Rec. 709 luma of the stored values, clamped to [0, 1].
//!
//! # EXIF
//! * Focal length in pixels, as pycolmap 4.2.1's `Bitmap.exif_focal_length()` (checked against
//!   it on the shared data): `FocalLengthIn35mmFilm > 0` → `f35 / 43.27 · √(w² + h²)` (CIPA: 43.27 mm
//!   is the diagonal of the 35 mm frame); else `FocalLength` (mm) with `FocalPlaneXResolution` and
//!   `FocalPlaneResolutionUnit` ∈ {2 inch, 3 cm, 4 mm, 5 µm} → `f_mm · pixels_per_mm`; else none.
//!   COLMAP additionally looks the camera's sensor width up in its built-in camera table
//!   (`CameraDatabase::QuerySensorWidth`); that table is not reproduced here, so such images get
//!   no EXIF focal length (and fall back to the default focal length of the caller).
//! * Orientation is read and reported but pixels are **not** rotated: COLMAP opens files with
//!   `oiio:reorient = 0`, so keypoints stay in stored-pixel coordinates and agree with COLMAP
//!   models of the same files.
//!
//! # Bad files
//! Every failure is an [`ImageError`] naming the file and the problem (empty file, not an
//! image, truncated data, too small, too large, over the decoder memory limit); nothing panics.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use gluemap_core::pipeline::stages::GrayImage;
use image::{DynamicImage, ImageFormat, ImageReader};

/// Why an image file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("{path}: cannot read the file: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error("{path}: the file is empty (0 bytes)")]
    Empty { path: PathBuf },
    #[error("{path}: not an image in a supported format (JPEG, PNG, TIFF)")]
    UnknownFormat { path: PathBuf },
    #[error("{path}: the {format} data is truncated or corrupt: {reason}")]
    Corrupt { path: PathBuf, format: &'static str, reason: String },
    #[error("{path}: the image is {width}x{height} px, smaller than the minimum of {min} px per side")]
    TooSmall { path: PathBuf, width: u32, height: u32, min: u32 },
    #[error("{path}: the image is {width}x{height} px, larger than the maximum of {max} px per side")]
    TooLarge { path: PathBuf, width: u32, height: u32, max: u32 },
    #[error(
        "{path}: decoding the {width}x{height} px image needs more than the decoder memory limit of {limit_mib} MiB"
    )]
    MemoryLimit { path: PathBuf, width: u32, height: u32, limit_mib: u64 },
    #[error("{path}: the file is {size} bytes, more than the limit of {limit} bytes")]
    FileTooLarge { path: PathBuf, size: u64, limit: u64 },
}

impl ImageError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Io { path, .. }
            | Self::Empty { path }
            | Self::UnknownFormat { path }
            | Self::Corrupt { path, .. }
            | Self::TooSmall { path, .. }
            | Self::TooLarge { path, .. }
            | Self::MemoryLimit { path, .. }
            | Self::FileTooLarge { path, .. } => path,
        }
    }
}

/// Limits checked before and while decoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecodeLimits {
    /// Smallest accepted side in pixels (SIFT finds nothing useful below this).
    pub min_side: u32,
    /// Largest accepted side in pixels.
    pub max_side: u32,
    /// Decoder memory limit in bytes (the `image` crate's `max_alloc`); the grey output
    /// (4 bytes per pixel) is checked against it too.
    pub max_alloc_bytes: u64,
    /// Largest accepted file size in bytes.
    pub max_file_bytes: u64,
}

impl Default for DecodeLimits {
    /// 16 px ≤ side ≤ 16384 px, 1 GiB decoder memory, 512 MiB files.
    fn default() -> Self {
        Self { min_side: 16, max_side: 16384, max_alloc_bytes: 1 << 30, max_file_bytes: 512 << 20 }
    }
}

/// EXIF values of an image (all optional).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ExifInfo {
    /// Focal length in pixels of the stored image (see the module docs for the formula).
    pub focal_length_px: Option<f64>,
    /// The EXIF `Orientation` tag (1–8); pixels are never rotated by it.
    pub orientation: Option<u16>,
}

/// A decoded image ready for feature extraction.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedImage {
    pub gray: GrayImage,
    /// Bits per channel of the stored samples (8, 16 or 32).
    pub bits_per_channel: u8,
    pub exif: ExifInfo,
}

/// Reads and decodes `path` (see the module docs).
pub fn read_image(path: &Path, limits: &DecodeLimits) -> Result<LoadedImage, ImageError> {
    let meta =
        std::fs::metadata(path).map_err(|e| ImageError::Io { path: path.to_path_buf(), reason: e.to_string() })?;
    if meta.is_dir() {
        return Err(ImageError::Io { path: path.to_path_buf(), reason: "it is a directory".into() });
    }
    if meta.len() > limits.max_file_bytes {
        return Err(ImageError::FileTooLarge {
            path: path.to_path_buf(),
            size: meta.len(),
            limit: limits.max_file_bytes,
        });
    }
    let bytes = std::fs::read(path).map_err(|e| ImageError::Io { path: path.to_path_buf(), reason: e.to_string() })?;
    decode_image(&bytes, path, limits)
}

/// Decodes an image held in memory; `path` only names it in errors.
pub fn decode_image(bytes: &[u8], path: &Path, limits: &DecodeLimits) -> Result<LoadedImage, ImageError> {
    let p = || path.to_path_buf();
    if bytes.is_empty() {
        return Err(ImageError::Empty { path: p() });
    }
    let format = image::guess_format(bytes).map_err(|_| ImageError::UnknownFormat { path: p() })?;
    let format_name = match format {
        ImageFormat::Jpeg => "JPEG",
        ImageFormat::Png => "PNG",
        ImageFormat::Tiff => "TIFF",
        _ => return Err(ImageError::UnknownFormat { path: p() }),
    };
    let corrupt = |reason: String| ImageError::Corrupt { path: p(), format: format_name, reason };
    let (width, height) = ImageReader::with_format(Cursor::new(bytes), format)
        .into_dimensions()
        .map_err(|e| corrupt(format!("cannot read the header: {e}")))?;
    if width.min(height) < limits.min_side {
        return Err(ImageError::TooSmall { path: p(), width, height, min: limits.min_side });
    }
    if width.max(height) > limits.max_side {
        return Err(ImageError::TooLarge { path: p(), width, height, max: limits.max_side });
    }
    let gray_bytes = 4 * width as u64 * height as u64;
    if gray_bytes > limits.max_alloc_bytes {
        return Err(ImageError::MemoryLimit { path: p(), width, height, limit_mib: limits.max_alloc_bytes >> 20 });
    }
    if format == ImageFormat::Jpeg && !jpeg_has_end_of_image(bytes) {
        return Err(corrupt("no end-of-image marker after the last scan (the file is cut short)".into()));
    }
    let mut reader = ImageReader::with_format(Cursor::new(bytes), format);
    let mut decode_limits = image::Limits::default();
    decode_limits.max_alloc = Some(limits.max_alloc_bytes);
    reader.limits(decode_limits);
    let decoded = reader.decode().map_err(|e| match e {
        image::ImageError::Limits(_) => {
            ImageError::MemoryLimit { path: p(), width, height, limit_mib: limits.max_alloc_bytes >> 20 }
        }
        e => corrupt(e.to_string()),
    })?;
    let bits_per_channel = (decoded.color().bytes_per_pixel() / decoded.color().channel_count()) * 8;
    let gray = to_gray(&decoded);
    let exif = read_exif(bytes, width, height);
    Ok(LoadedImage { gray, bits_per_channel, exif })
}

/// Rec. 709 luma weights of `Bitmap::CloneAsGrey`.
const LUMA: [f32; 3] = [0.2126, 0.7152, 0.0722];

/// COLMAP's 8-bit grey value of an RGB pixel (`std::round` in `f32`, half away from zero).
#[inline]
pub fn colmap_grey_u8(r: u8, g: u8, b: u8) -> u8 {
    let v = LUMA[0] * r as f32 + LUMA[1] * g as f32 + LUMA[2] * b as f32;
    v.round().clamp(0.0, 255.0) as u8
}

fn gray_image(width: u32, height: u32, data: Vec<f32>) -> GrayImage {
    GrayImage { width, height, data }
}

/// The grey conversion described in the module docs.
fn to_gray(img: &DynamicImage) -> GrayImage {
    let (w, h) = (img.width(), img.height());
    const S8: f32 = 1.0 / 255.0;
    const S16: f32 = 1.0 / 65535.0;
    let luma = |r: f32, g: f32, b: f32| LUMA[0] * r + LUMA[1] * g + LUMA[2] * b;
    let data: Vec<f32> = match img {
        DynamicImage::ImageLuma8(b) => b.as_raw().iter().map(|&v| v as f32 * S8).collect(),
        DynamicImage::ImageLumaA8(b) => b.as_raw().chunks_exact(2).map(|p| p[0] as f32 * S8).collect(),
        DynamicImage::ImageRgb8(b) => {
            b.as_raw().chunks_exact(3).map(|p| colmap_grey_u8(p[0], p[1], p[2]) as f32 * S8).collect()
        }
        DynamicImage::ImageRgba8(b) => {
            b.as_raw().chunks_exact(4).map(|p| colmap_grey_u8(p[0], p[1], p[2]) as f32 * S8).collect()
        }
        DynamicImage::ImageLuma16(b) => b.as_raw().iter().map(|&v| v as f32 * S16).collect(),
        DynamicImage::ImageLumaA16(b) => b.as_raw().chunks_exact(2).map(|p| p[0] as f32 * S16).collect(),
        DynamicImage::ImageRgb16(b) => {
            b.as_raw().chunks_exact(3).map(|p| luma(p[0] as f32, p[1] as f32, p[2] as f32) * S16).collect()
        }
        DynamicImage::ImageRgba16(b) => {
            b.as_raw().chunks_exact(4).map(|p| luma(p[0] as f32, p[1] as f32, p[2] as f32) * S16).collect()
        }
        other => other.to_rgb32f().as_raw().chunks_exact(3).map(|p| luma(p[0], p[1], p[2]).clamp(0.0, 1.0)).collect(),
    };
    gray_image(w, h, data)
}

/// Whether a JPEG stream has an end-of-image marker (`FF D9`) after its last start-of-scan
/// (`FF DA`). Entropy-coded data byte-stuffs `FF`, so `FF D9` there is always a real marker;
/// an EXIF thumbnail's own markers come before the main image's scans.
fn jpeg_has_end_of_image(bytes: &[u8]) -> bool {
    let last_sos = bytes.windows(2).rposition(|w| w == [0xFF, 0xDA]);
    match last_sos {
        None => false,
        Some(sos) => bytes[sos..].windows(2).any(|w| w == [0xFF, 0xD9]),
    }
}

/// EXIF focal length and orientation; a file without (readable) EXIF gives `ExifInfo::default()`.
pub fn read_exif(bytes: &[u8], width: u32, height: u32) -> ExifInfo {
    let Ok(exif) = exif::Reader::new().read_from_container(&mut Cursor::new(bytes)) else {
        return ExifInfo::default();
    };
    let field = |tag: exif::Tag| exif.get_field(tag, exif::In::PRIMARY);
    let as_f32 = |tag: exif::Tag| -> Option<f32> {
        let f = field(tag)?;
        match &f.value {
            exif::Value::Rational(v) => v.first().map(|r| r.to_f64() as f32),
            exif::Value::SRational(v) => v.first().map(|r| r.to_f64() as f32),
            exif::Value::Float(v) => v.first().copied(),
            exif::Value::Double(v) => v.first().map(|&d| d as f32),
            value => value.get_uint(0).map(|u| u as f32),
        }
    };
    let as_uint = |tag: exif::Tag| field(tag).and_then(|f| f.value.get_uint(0));
    let tags = ExifFocalTags {
        focal_length_35mm: as_f32(exif::Tag::FocalLengthIn35mmFilm),
        focal_length_mm: as_f32(exif::Tag::FocalLength),
        focal_plane_x_resolution: as_f32(exif::Tag::FocalPlaneXResolution),
        focal_plane_resolution_unit: as_uint(exif::Tag::FocalPlaneResolutionUnit),
    };
    ExifInfo {
        focal_length_px: exif_focal_length(&tags, width, height),
        orientation: as_uint(exif::Tag::Orientation).and_then(|o| u16::try_from(o).ok()),
    }
}

/// The EXIF tags `Bitmap::ExifFocalLength` reads (as `f32`, OpenImageIO's "float" attribute).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ExifFocalTags {
    pub focal_length_35mm: Option<f32>,
    pub focal_length_mm: Option<f32>,
    pub focal_plane_x_resolution: Option<f32>,
    pub focal_plane_resolution_unit: Option<u32>,
}

/// COLMAP 4.2's `Bitmap::ExifFocalLength` without the camera-table lookup (module docs).
pub fn exif_focal_length(tags: &ExifFocalTags, width: u32, height: u32) -> Option<f64> {
    if let Some(f35) = tags.focal_length_35mm.filter(|&f| f > 0.0) {
        let (w, h) = (width as f64, height as f64);
        return Some(f35 as f64 / 43.27 * (w * w + h * h).sqrt());
    }
    let f_mm = tags.focal_length_mm.filter(|&f| f > 0.0)?;
    let res = tags.focal_plane_x_resolution?;
    let pixels_per_mm = match tags.focal_plane_resolution_unit? {
        2 => res as f64 / 25.4,
        3 => res as f64 / 10.0,
        4 => res as f64,
        5 => res as f64 * 1000.0,
        _ => return None,
    };
    Some(f_mm as f64 * pixels_per_mm)
}

/// File extensions (lower case) that [`read_image`] is expected to decode.
pub const IMAGE_EXTENSIONS: &[&str] = &["jpg", "jpeg", "png", "tif", "tiff"];

/// Whether `path` has one of [`IMAGE_EXTENSIONS`] (case-insensitive).
pub fn has_image_extension(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| x.eq_ignore_ascii_case(e)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, Rgb, Rgba};

    fn encode(img: DynamicImage, format: ImageFormat) -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        img.write_to(&mut out, format).unwrap();
        out.into_inner()
    }

    fn p() -> &'static Path {
        Path::new("test.img")
    }

    #[test]
    fn rgb_png_grey_is_colmaps_rounded_luma() {
        let img = ImageBuffer::from_fn(32, 20, |x, y| Rgb([(x * 7) as u8, (y * 11) as u8, ((x + y) * 3) as u8]));
        let bytes = encode(DynamicImage::ImageRgb8(img.clone()), ImageFormat::Png);
        let out = decode_image(&bytes, p(), &DecodeLimits::default()).unwrap();
        assert_eq!((out.gray.width, out.gray.height, out.bits_per_channel), (32, 20, 8));
        for (i, px) in img.pixels().enumerate() {
            let expect = (0.2126f32 * px[0] as f32 + 0.7152 * px[1] as f32 + 0.0722 * px[2] as f32).round() / 255.0;
            assert!((out.gray.data[i] - expect).abs() < 1e-7, "pixel {i}");
        }
        // 8-bit grey values are multiples of 1/255.
        assert!(out.gray.data.iter().all(|v| ((v * 255.0).round() - v * 255.0).abs() < 1e-4));
    }

    #[test]
    fn alpha_is_dropped_not_premultiplied() {
        let img = ImageBuffer::from_fn(16, 16, |_, _| Rgba([200u8, 200, 200, 0]));
        let out = decode_image(&encode(DynamicImage::ImageRgba8(img), ImageFormat::Png), p(), &DecodeLimits::default())
            .unwrap();
        assert!(out.gray.data.iter().all(|&v| (v - 200.0 / 255.0).abs() < 1e-6));
    }

    #[test]
    fn sixteen_bit_keeps_full_precision() {
        let img: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_fn(16, 16, |x, y| Luma([(x * 4096 + y) as u16]));
        let out =
            decode_image(&encode(DynamicImage::ImageLuma16(img), ImageFormat::Png), p(), &DecodeLimits::default())
                .unwrap();
        assert_eq!(out.bits_per_channel, 16);
        // Pixel (x=3, y=1) is row 1, column 3.
        assert!((out.gray.data[16 + 3] - (3.0 * 4096.0 + 1.0) / 65535.0).abs() < 1e-7);
        // (x=0, y=1) = 1: one 16-bit step survives (an 8-bit conversion would give 0).
        assert!((out.gray.data[16] - 1.0 / 65535.0).abs() < 1e-9);
    }

    #[test]
    fn grey_jpeg_and_tiff_decode() {
        let img = ImageBuffer::from_fn(40, 30, |x, y| Luma([((x * y) % 256) as u8]));
        for format in [ImageFormat::Jpeg, ImageFormat::Tiff] {
            let out =
                decode_image(&encode(DynamicImage::ImageLuma8(img.clone()), format), p(), &DecodeLimits::default())
                    .unwrap();
            assert_eq!((out.gray.width, out.gray.height), (40, 30), "{format:?}");
            assert!(out.gray.data.iter().all(|v| (0.0..=1.0).contains(v)));
        }
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let l = DecodeLimits::default();
        assert!(matches!(decode_image(&[], p(), &l), Err(ImageError::Empty { .. })));
        assert!(matches!(decode_image(b"hello, this is text", p(), &l), Err(ImageError::UnknownFormat { .. })));
        let tiny = encode(DynamicImage::ImageLuma8(ImageBuffer::from_pixel(1, 1, Luma([0u8]))), ImageFormat::Png);
        assert!(matches!(decode_image(&tiny, p(), &l), Err(ImageError::TooSmall { width: 1, height: 1, .. })));
        let wide = encode(DynamicImage::ImageLuma8(ImageBuffer::from_pixel(20000, 16, Luma([0u8]))), ImageFormat::Png);
        let e = decode_image(&wide, p(), &l).unwrap_err();
        assert!(matches!(e, ImageError::TooLarge { width: 20000, .. }), "{e}");
        assert!(e.to_string().starts_with("test.img: "), "{e}");
        let small_mem = DecodeLimits { max_alloc_bytes: 1000, ..l };
        let img = encode(DynamicImage::ImageLuma8(ImageBuffer::from_pixel(64, 64, Luma([0u8]))), ImageFormat::Png);
        assert!(matches!(decode_image(&img, p(), &small_mem), Err(ImageError::MemoryLimit { .. })));
    }

    #[test]
    fn truncated_files_are_corrupt() {
        let l = DecodeLimits::default();
        let img = DynamicImage::ImageRgb8(ImageBuffer::from_fn(64, 48, |x, y| Rgb([(x * 3) as u8, (y * 5) as u8, 7])));
        for format in [ImageFormat::Jpeg, ImageFormat::Png] {
            let bytes = encode(img.clone(), format);
            let cut = &bytes[..bytes.len() * 2 / 3];
            let e = decode_image(cut, p(), &l).unwrap_err();
            assert!(matches!(e, ImageError::Corrupt { .. }), "{format:?}: {e}");
        }
        // Header only.
        let bytes = encode(img, ImageFormat::Jpeg);
        assert!(decode_image(&bytes[..30], p(), &l).is_err());
    }

    #[test]
    fn exif_focal_length_matches_colmap() {
        // lund_door DSC_0003.JPG (Nikon D60, 1296x1936): FocalLengthIn35mmFilm = 43;
        // pycolmap 4.2.1 Bitmap.exif_focal_length() = 2315.207699756449.
        let tags = ExifFocalTags { focal_length_35mm: Some(43.0), focal_length_mm: Some(29.0), ..Default::default() };
        let f = exif_focal_length(&tags, 1296, 1936).unwrap();
        assert!((f - 2315.207699756449).abs() < 1e-9, "{f}");
        // Focal plane resolution in inches: 4.0 mm at 2540 px/inch = 100 px/mm → 400 px.
        let tags = ExifFocalTags {
            focal_length_35mm: Some(0.0),
            focal_length_mm: Some(4.0),
            focal_plane_x_resolution: Some(2540.0),
            focal_plane_resolution_unit: Some(2),
        };
        assert!((exif_focal_length(&tags, 100, 100).unwrap() - 400.0).abs() < 1e-3);
        assert_eq!(exif_focal_length(&ExifFocalTags { focal_plane_resolution_unit: Some(1), ..tags }, 100, 100), None);
        assert_eq!(exif_focal_length(&ExifFocalTags::default(), 100, 100), None);
    }

    #[test]
    fn extensions() {
        assert!(has_image_extension(Path::new("a/B.JPG")));
        assert!(has_image_extension(Path::new("x.tiff")));
        assert!(!has_image_extension(Path::new("x.txt")));
        assert!(!has_image_extension(Path::new("jpg")));
    }
}
