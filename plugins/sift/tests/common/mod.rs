//! Helpers shared by the integration tests: real images from `../shared/data` and the pycolmap oracle.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use gluemap_core::pipeline::stages::Features;

/// The workspace root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `../shared/data` next to the repository, or `$GLUEMAP_DATA`.
pub fn data_dir() -> PathBuf {
    std::env::var("GLUEMAP_DATA").map(PathBuf::from).unwrap_or_else(|_| repo_root().join("../shared/data"))
}

fn under_ci() -> bool {
    std::env::var("CI").map(|v| v == "true" || v == "1").unwrap_or(false)
}

/// An 8-bit grey image.
#[derive(Clone)]
pub struct Grey {
    pub w: usize,
    pub h: usize,
    pub data: Vec<u8>,
}

impl Grey {
    pub fn to_f32(&self) -> Vec<f32> {
        self.data.iter().map(|&v| v as f32 / 255.0).collect()
    }

    pub fn crop(&self, x0: usize, y0: usize, w: usize, h: usize) -> Grey {
        let mut data = Vec::with_capacity(w * h);
        for y in y0..y0 + h {
            data.extend_from_slice(&self.data[y * self.w + x0..y * self.w + x0 + w]);
        }
        Grey { w, h, data }
    }

    pub fn write_pgm(&self, path: &Path) {
        let mut bytes = format!("P5\n{} {}\n255\n", self.w, self.h).into_bytes();
        bytes.extend_from_slice(&self.data);
        std::fs::write(path, bytes).expect("write pgm");
    }
}

/// A real image of the shared data set as COLMAP's 8-bit grey (Rec. 709 luma, rounded), or `None`
/// (with a message; a failure under CI) when the data set is not there.
pub fn real_image(test: &str, rel: &str) -> Option<Grey> {
    let path = data_dir().join(rel);
    if !path.exists() {
        if under_ci() {
            panic!("{test}: {} is missing under CI", path.display());
        }
        eprintln!("SKIPPED {test}: {} not found", path.display());
        return None;
    }
    let rgb = image::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8();
    let data = rgb
        .pixels()
        .map(|p| {
            let [r, g, b] = p.0;
            (0.2126 * r as f64 + 0.7152 * g as f64 + 0.0722 * b as f64).round().clamp(0.0, 255.0) as u8
        })
        .collect();
    Some(Grey { w: rgb.width() as usize, h: rgb.height() as usize, data })
}

/// The Python interpreter with pycolmap, or `None` after a loud skip message; panics under CI.
pub fn require_pycolmap(test: &str) -> Option<PathBuf> {
    let py =
        std::env::var("GLUEMAP_PYTHON").map(PathBuf::from).unwrap_or_else(|_| repo_root().join(".venv/bin/python"));
    let ok =
        Command::new(&py).args(["-c", "import pycolmap, numpy"]).output().map(|o| o.status.success()).unwrap_or(false);
    if ok {
        return Some(py);
    }
    if under_ci() {
        panic!("{test}: pycolmap is required under CI but {} cannot import it", py.display());
    }
    eprintln!("SKIPPED {test}: no Python with pycolmap (set GLUEMAP_PYTHON or create .venv)");
    None
}

/// pycolmap's CPU SIFT (default options) on `img`: keypoints (x, y, scale, orientation) and descriptors.
pub fn pycolmap_sift(python: &Path, img: &Grey) -> (Vec<[f32; 4]>, Vec<u8>) {
    let dir = tempfile::tempdir().expect("tempdir");
    let pgm = dir.path().join("img.pgm");
    img.write_pgm(&pgm);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/pycolmap_sift.py");
    let prefix = dir.path().join("out");
    let out = Command::new(python).arg(&script).arg(&pgm).arg(&prefix).output().expect("start python");
    assert!(out.status.success(), "pycolmap_sift.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let kp_bytes = std::fs::read(prefix.with_extension("kp.f32")).expect("kp");
    let desc = std::fs::read(prefix.with_extension("desc.u8")).expect("desc");
    let kps = kp_bytes
        .chunks_exact(16)
        .map(|c| std::array::from_fn(|i| f32::from_le_bytes(c[4 * i..4 * i + 4].try_into().expect("4 bytes"))))
        .collect();
    (kps, desc)
}

/// Keypoints of `f` as (x, y, scale, orientation).
pub fn frames(f: &Features) -> Vec<[f32; 4]> {
    f.keypoints.iter().map(|k| [k.xy.x, k.xy.y, k.scale, k.orientation]).collect()
}

/// For each frame of `a`, the index of an unused frame of `b` within `pos_tol` pixels whose scale
/// agrees within the relative `scale_tol` (and orientation within `ori_tol` radians when given).
pub fn match_frames(
    a: &[[f32; 4]],
    b: &[[f32; 4]],
    pos_tol: f32,
    scale_tol: f32,
    ori_tol: Option<f32>,
) -> Vec<Option<usize>> {
    let cell = pos_tol.max(0.5);
    let key = |x: f32, y: f32| ((x / cell).floor() as i64, (y / cell).floor() as i64);
    let mut grid: std::collections::HashMap<(i64, i64), Vec<usize>> = std::collections::HashMap::new();
    for (j, f) in b.iter().enumerate() {
        grid.entry(key(f[0], f[1])).or_default().push(j);
    }
    let mut used = vec![false; b.len()];
    a.iter()
        .map(|f| {
            let (cx, cy) = key(f[0], f[1]);
            let mut best: Option<(usize, f32)> = None;
            for gx in cx - 1..=cx + 1 {
                for gy in cy - 1..=cy + 1 {
                    for &j in grid.get(&(gx, gy)).map(|v| v.as_slice()).unwrap_or(&[]) {
                        let g = b[j];
                        let d = ((g[0] - f[0]).powi(2) + (g[1] - f[1]).powi(2)).sqrt();
                        let ds = (g[2] - f[2]).abs() / f[2];
                        let dori = {
                            let t = (g[3] - f[3]).rem_euclid(std::f32::consts::TAU);
                            t.min(std::f32::consts::TAU - t)
                        };
                        if used[j] || d >= pos_tol || ds >= scale_tol || ori_tol.is_some_and(|t| dori >= t) {
                            continue;
                        }
                        if best.is_none_or(|(_, bd)| d < bd) {
                            best = Some((j, d));
                        }
                    }
                }
            }
            if let Some((j, _)) = best {
                used[j] = true;
            }
            best.map(|(j, _)| j)
        })
        .collect()
}
