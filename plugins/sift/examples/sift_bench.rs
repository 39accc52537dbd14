//! Times SIFT extraction on image files and optionally dumps the results for comparison with
//! pycolmap (`sift_bench_pycolmap.py`, `compare_pycolmap.py`).
//!
//! ```text
//! cargo run -p gluemap-sift --profile bench-fast --example sift_bench -- \
//!     [--threads N] [--parallel-images] [--dump DIR] IMAGE...
//! ```
//! Grey conversion as COLMAP's (pycolmap 4.2.1's) reader: `round(0.2126 R + 0.7152 G + 0.0722 B)` on the 8-bit
//! RGB values (`image`'s own `to_luma8` truncates instead of rounding), then /255.
//! `--threads N` sizes the rayon pool; `--parallel-images` extracts several images at once (nested
//! rayon), otherwise images run one after the other with parallelism inside each.
//! `--dump DIR` writes `<stem>.pgm` (the grey image), `<stem>.kp.f32` (x, y, scale, orientation per
//! feature) and `<stem>.desc.u8` (128 bytes per feature).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use gluemap_sift::{Sift, SiftOptions};
use rayon::prelude::*;

fn main() {
    let mut threads = 0usize;
    let mut parallel_images = false;
    let mut dump: Option<PathBuf> = None;
    let mut paths = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--threads" => threads = args.next().and_then(|v| v.parse().ok()).expect("--threads N"),
            "--parallel-images" => parallel_images = true,
            "--dump" => dump = Some(PathBuf::from(args.next().expect("--dump DIR"))),
            _ => paths.push(PathBuf::from(a)),
        }
    }
    if threads > 0 {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build_global().expect("rayon pool");
    }
    let t_load = Instant::now();
    let images: Vec<(PathBuf, image::GrayImage)> = paths
        .iter()
        .map(|p| (p.clone(), colmap_grey(&image::open(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))))
        .collect();
    eprintln!("decoded {} images in {:.3} s", images.len(), t_load.elapsed().as_secs_f64());
    let sift = Sift::new(SiftOptions::default());
    let run = |i: usize| {
        let img = &images[i].1;
        let data: Vec<f32> = img.as_raw().iter().map(|&v| v as f32 / 255.0).collect();
        let t = Instant::now();
        let f = sift.extract_features(img.width() as usize, img.height() as usize, &data).expect("extraction");
        let dt = t.elapsed().as_secs_f64();
        (i, f, dt)
    };
    let t_all = Instant::now();
    let results: Vec<_> = if parallel_images {
        (0..images.len()).into_par_iter().map(run).collect()
    } else {
        (0..images.len()).map(run).collect()
    };
    let total = t_all.elapsed().as_secs_f64();
    for (i, f, dt) in &results {
        let (path, img) = &images[*i];
        println!("{}\t{}x{}\t{} features\t{:.3} s", path.display(), img.width(), img.height(), f.keypoints.len(), dt);
        if let Some(dir) = &dump {
            write_dump(dir, path, img, f);
        }
    }
    println!(
        "TOTAL {} images {:.3} s wall ({} threads, {})",
        results.len(),
        total,
        rayon::current_num_threads(),
        if parallel_images { "parallel images" } else { "sequential images" }
    );
}

/// COLMAP's 8-bit grey: Rec. 709 luma of the 8-bit RGB values, rounded to nearest.
fn colmap_grey(img: &image::DynamicImage) -> image::GrayImage {
    let rgb = img.to_rgb8();
    image::GrayImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let [r, g, b] = rgb.get_pixel(x, y).0;
        let l = 0.2126 * r as f64 + 0.7152 * g as f64 + 0.0722 * b as f64;
        image::Luma([l.round().clamp(0.0, 255.0) as u8])
    })
}

fn write_dump(dir: &Path, path: &Path, img: &image::GrayImage, f: &gluemap_core::pipeline::stages::Features) {
    std::fs::create_dir_all(dir).expect("dump dir");
    // <scene>_<image stem>, the scene being the folder above `images/`.
    let scene = path.parent().and_then(|p| p.parent()).and_then(|p| p.file_name());
    let stem = path.file_stem().expect("file name").to_string_lossy().into_owned();
    let stem = match scene {
        Some(s) => format!("{}_{stem}", s.to_string_lossy()),
        None => stem,
    };
    let mut pgm = std::fs::File::create(dir.join(format!("{stem}.pgm"))).expect("pgm");
    write!(pgm, "P5\n{} {}\n255\n", img.width(), img.height()).expect("pgm");
    pgm.write_all(img.as_raw()).expect("pgm");
    let mut kp = Vec::with_capacity(16 * f.keypoints.len());
    for k in &f.keypoints {
        for v in [k.xy.x, k.xy.y, k.scale, k.orientation] {
            kp.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(dir.join(format!("{stem}.kp.f32")), kp).expect("kp");
    std::fs::write(dir.join(format!("{stem}.desc.u8")), &f.descriptors).expect("desc");
}
