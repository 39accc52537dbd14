//! Sparse-model IO benchmark driver (used by `bench/model_io/run.sh`).
//!
//! ```text
//! model_io_bench gen DIR [--images N] [--points N] [--track L] [--extra K]
//!     writes a synthetic binary model: N images (2 cameras, trivial rigs, one frame per
//!     image), N points with tracks of length L−2..L+2 over consecutive images, and K extra
//!     2D points without 3D point per image.
//! model_io_bench time DIR OUT [--repeat R]
//!     best-of-R wall time of read_model_binary(DIR) and of write_model(.., OUT, Binary);
//!     prints one JSON line {"read_s": .., "write_s": .., ...}.
//! ```

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use gluemap_core::scene::{Camera, CameraModelId, Image, Point2D, Point3D, Reconstruction, Rigid3, TrackElement};
use gluemap_interop::model::{read_model_binary, write_model, ModelFormat};
use nalgebra::{UnitQuaternion, Vector2, Vector3};

/// SplitMix64: a tiny deterministic generator (no dependency needed).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

fn arg(args: &[String], name: &str, default: u64) -> Result<u64, String> {
    match args.iter().position(|a| a == name) {
        None => Ok(default),
        Some(i) => args.get(i + 1).and_then(|v| v.parse().ok()).ok_or(format!("{name} needs a number")),
    }
}

fn generate(num_images: u32, num_points: u64, track: u64, extra: u64) -> Reconstruction {
    let mut rng = Rng(2024);
    let mut rec = Reconstruction::new();
    for cam in 1..=2u32 {
        let mut c = Camera::new(cam, CameraModelId::OpenCv, 1500.0 + cam as f64, 1920, 1080);
        c.params[4] = -0.05;
        c.params[6] = 1e-4;
        rec.cameras.insert(cam, c);
    }
    let mut images: Vec<Image> = (1..=num_images)
        .map(|id| Image {
            image_id: id,
            name: format!("seq{:02}/frame_{:06}.jpg", id % 7, id),
            camera_id: 1 + id % 2,
            frame_id: id,
            points2d: Vec::new(),
        })
        .collect();
    let n_img = num_images as u64;
    for pid in 1..=num_points {
        // Tracks over a few consecutive images around the point's "home" image.
        let home = (pid - 1) * n_img / num_points;
        let len = (track + rng.below(5)).saturating_sub(2).clamp(2, n_img);
        let mut t = Vec::with_capacity(len as usize);
        for k in 0..len {
            let image_idx = ((home + k) % n_img) as usize;
            let im = &mut images[image_idx];
            let idx = im.points2d.len() as u32;
            im.points2d
                .push(Point2D { xy: Vector2::new(rng.unit() * 1920.0, rng.unit() * 1080.0), point3d_id: Some(pid) });
            t.push(TrackElement { image_id: im.image_id, point2d_idx: idx });
        }
        let xyz = Vector3::new(rng.unit() * 100.0 - 50.0, rng.unit() * 20.0 - 10.0, rng.unit() * 100.0);
        let color = [rng.next() as u8, rng.next() as u8, rng.next() as u8];
        rec.points3d.insert(pid, Point3D { xyz, color, error: rng.unit() * 2.0, track: t });
    }
    for im in &mut images {
        for _ in 0..extra {
            im.points2d.push(Point2D { xy: Vector2::new(rng.unit() * 1920.0, rng.unit() * 1080.0), point3d_id: None });
        }
        let q = UnitQuaternion::from_euler_angles(rng.unit() * 6.0, rng.unit() * 6.0, rng.unit() * 6.0);
        let pose = Rigid3::new(q, Vector3::new(rng.unit() * 10.0, rng.unit(), rng.unit() * 10.0));
        rec.add_image_with_trivial_frame(im.clone(), Some(pose));
    }
    rec
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("gen") => {
            let dir = PathBuf::from(args.get(1).ok_or("gen DIR")?);
            let rec = generate(
                arg(&args, "--images", 2000)? as u32,
                arg(&args, "--points", 1_000_000)?,
                arg(&args, "--track", 5)?,
                arg(&args, "--extra", 500)?,
            );
            write_model(&rec, &dir, ModelFormat::Binary).map_err(|e| e.to_string())?;
            let obs: usize = rec.points3d.values().map(|p| p.track.len()).sum();
            let p2d: usize = rec.images.values().map(|im| im.points2d.len()).sum();
            println!(
                "wrote {}: {} images, {} points3D, {} observations, {} points2D",
                dir.display(),
                rec.images.len(),
                rec.points3d.len(),
                obs,
                p2d
            );
            Ok(())
        }
        Some("time") => {
            let dir = PathBuf::from(args.get(1).ok_or("time DIR OUT")?);
            let out = PathBuf::from(args.get(2).ok_or("time DIR OUT")?);
            let repeat = arg(&args, "--repeat", 3)?.max(1);
            let mut read_s = f64::INFINITY;
            let mut rec = None;
            for _ in 0..repeat {
                drop(rec.take());
                let t = Instant::now();
                let r = read_model_binary(&dir).map_err(|e| e.to_string())?;
                read_s = read_s.min(t.elapsed().as_secs_f64());
                rec = Some(r);
            }
            let rec = rec.ok_or("no model")?;
            let mut write_s = f64::INFINITY;
            for _ in 0..repeat {
                let t = Instant::now();
                write_model(&rec, &out, ModelFormat::Binary).map_err(|e| e.to_string())?;
                write_s = write_s.min(t.elapsed().as_secs_f64());
            }
            println!(
                "{{\"read_s\": {read_s:.4}, \"write_s\": {write_s:.4}, \"images\": {}, \"points3D\": {}, \"repeat\": {repeat}}}",
                rec.images.len(),
                rec.points3d.len()
            );
            Ok(())
        }
        _ => {
            Err("usage: model_io_bench gen DIR [--images N --points N --track L --extra K] | time DIR OUT [--repeat R]"
                .into())
        }
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("model_io_bench: {e}");
            ExitCode::FAILURE
        }
    }
}
