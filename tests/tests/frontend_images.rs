//! `gluemap_interop::images` against pycolmap 4.2.1's `Bitmap.read(path, as_rgb=False)` and
//! `Bitmap.exif_focal_length()` on real files of the shared data:
//!
//! * PNG (templeSparseRing): grey values bit-identical;
//! * JPEG (fountain-P11, lund_door): ≤ 2 grey levels apart on ≤ 5 % of the pixels (zune-jpeg vs
//!   libjpeg-turbo IDCT / chroma upsampling), identical size;
//! * EXIF focal length in pixels equal to pycolmap's (lund_door: 35 mm equivalent; a file without
//!   EXIF: none).

use std::path::Path;
use std::process::Command;

use gluemap_interop::images::{read_image, DecodeLimits};
use gluemap_tests::{require_pycolmap, shared_data_dir};

const SCRIPT: &str = r#"
import sys, pycolmap
b = pycolmap.Bitmap.read(sys.argv[1], False)
open(sys.argv[2], "wb").write(b.to_array().astype("uint8").tobytes())
f = b.exif_focal_length()
print(b.width, b.height, "none" if f is None else repr(f))
"#;

fn compare(python: &Path, image: &Path, max_diff: u8, max_fraction: f64) {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("grey.raw");
    let out = Command::new(python).arg("-c").arg(SCRIPT).arg(image).arg(&raw).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let fields: Vec<&str> = stdout.split_whitespace().collect();
    let (w, h): (u32, u32) = (fields[0].parse().unwrap(), fields[1].parse().unwrap());
    let theirs = std::fs::read(&raw).unwrap();

    let ours = read_image(image, &DecodeLimits::default()).unwrap();
    assert_eq!((ours.gray.width, ours.gray.height), (w, h), "{}", image.display());
    assert_eq!(theirs.len(), ours.gray.data.len());
    let mut differ = 0usize;
    for (a, &b) in ours.gray.data.iter().zip(&theirs) {
        let a8 = (a * 255.0).round() as i32;
        let d = (a8 - b as i32).unsigned_abs();
        assert!(d <= max_diff as u32, "{}: grey values {a8} vs {b}", image.display());
        differ += (d > 0) as usize;
    }
    let fraction = differ as f64 / theirs.len() as f64;
    assert!(fraction <= max_fraction, "{}: {:.2} % of pixels differ", image.display(), 100.0 * fraction);
    match fields[2] {
        "none" => assert_eq!(ours.exif.focal_length_px, None, "{}", image.display()),
        f => {
            let f: f64 = f.parse().unwrap();
            let o = ours.exif.focal_length_px.expect("EXIF focal length");
            assert!((o - f).abs() < 1e-6 * f, "{}: focal {o} vs pycolmap {f}", image.display());
        }
    }
}

#[test]
fn decoding_and_exif_match_pycolmap() {
    let Some(python) = require_pycolmap("decoding_and_exif_match_pycolmap") else { return };
    let data = shared_data_dir();
    compare(&python, &data.join("templeSparseRing/images/templeSR0003.png"), 0, 0.0);
    compare(&python, &data.join("fountain-P11/images/0000.jpg"), 2, 0.05);
    compare(&python, &data.join("lund_door/images/DSC_0003.JPG"), 2, 0.05);
}
