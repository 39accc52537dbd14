//! Rendering-time benchmark (bench/synth/README.md): renders `--images N` views of each kind at
//! `--size WxH` and prints seconds per image; `--write DIR` also writes scene folders (PNG + npy +
//! GT), timing the whole `write_scene`.
//!
//! `cargo run -p gluemap-synth --profile bench-fast --example render_bench -- --images 20`

use std::time::Instant;

use gluemap_synth::render::RayTable;
use gluemap_synth::{build_scene, writer, SceneKind, SceneOptions, ALL_SCENE_KINDS};

/// CPU seconds (user + system) of this process so far, from /proc/self/stat (Linux); the machine
/// is shared, so wall time alone over-states the cost when other jobs run.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the ")" that ends the command name: utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).cloned();
    let images: usize = value("--images").map(|v| v.parse().expect("--images N")).unwrap_or(10);
    let size = value("--size").unwrap_or_else(|| "640x480".into());
    let (w, h) = size.split_once('x').expect("--size WxH");
    let (width, height): (u32, u32) = (w.parse().expect("width"), h.parse().expect("height"));
    let kinds: Vec<SceneKind> = match value("--kinds") {
        Some(k) => k.split(',').map(|s| s.parse().expect("kind")).collect(),
        None => ALL_SCENE_KINDS.to_vec(),
    };
    let supersample: u32 = value("--supersample").map(|v| v.parse().expect("--supersample s")).unwrap_or(2);
    let write = value("--write");
    let threads = rayon::current_num_threads();
    println!("{threads} threads; CPU s/image = (user + system CPU time) / images");
    println!("| kind | images | size | build (s) | ray table (s) | wall s/image | CPU s/image | primitives |");
    println!("|---|---|---|---|---|---|---|---|");
    for kind in kinds {
        let opts = SceneOptions { num_images: images, width, height, supersample, ..SceneOptions::new(kind) };
        let t0 = Instant::now();
        let scene = build_scene(&opts).expect("scene");
        let t_build = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let table = RayTable::new(scene.camera(), supersample);
        let t_table = t1.elapsed().as_secs_f64();
        let cpu0 = cpu_seconds();
        let per_image = if let Some(dir) = &write {
            let out = std::path::Path::new(dir).join(kind.name());
            let t = Instant::now();
            writer::write_scene(&scene, &out, true, &mut |_| {}).expect("write");
            t.elapsed().as_secs_f64() / images as f64
        } else {
            let t = Instant::now();
            let mut checksum = 0u64;
            for id in scene.image_ids() {
                let v = scene.render_view(id, &table).expect("render");
                checksum = checksum.wrapping_add(v.rgb.iter().map(|&x| x as u64).sum::<u64>());
            }
            std::hint::black_box(checksum);
            t.elapsed().as_secs_f64() / images as f64
        };
        let cpu_per_image = (cpu_seconds() - cpu0) / images as f64;
        println!(
            "| {kind} | {images} | {width}x{height} | {t_build:.4} | {t_table:.3} | {per_image:.4} | {cpu_per_image:.4} | {} |",
            scene.geometry.primitives.len()
        );
    }
}
