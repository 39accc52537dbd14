//! VLAD retrieval on a mix of scenes: how many retrieved pairs join images of the same scene.
//!
//! Each argument is a directory of `*.u8` files (row-major uint8 SIFT, 128 bytes per row, one file
//! per image; `core/examples/dump_descriptors.py` writes them from a COLMAP database). Images of
//! different directories are different scenes, so a cross-directory pair is a retrieval error.
//!
//! ```text
//! cargo run --release -p gluemap-retrieval --example vlad_recall -- [--k K] DIR...
//! ```

use std::time::Instant;

use gluemap_core::pipeline::stages::{Features, RetrievalInput, Retriever};
use gluemap_retrieval::Vlad;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut k = 5;
    if let Some(p) = args.iter().position(|a| a == "--k") {
        k = args.get(p + 1).ok_or("--k needs a number")?.parse()?;
        args.drain(p..p + 2);
    }
    if args.is_empty() {
        return Err("usage: vlad_recall [--k K] DIR...".into());
    }
    let mut scene_of = Vec::new();
    let mut names = Vec::new();
    let mut features = Vec::new();
    for (scene, dir) in args.iter().enumerate() {
        let mut files: Vec<_> = std::fs::read_dir(dir)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "u8"))
            .collect();
        files.sort();
        for f in files {
            let descriptors = std::fs::read(&f)?;
            features.push(Features { keypoints: Vec::new(), descriptor_dim: 128, descriptors });
            names.push(format!("{scene}/{}", f.display()));
            scene_of.push(scene);
        }
    }
    let inputs: Vec<RetrievalInput<'_>> = features
        .iter()
        .zip(&names)
        .enumerate()
        .map(|(i, (f, name))| RetrievalInput { image_id: i as u32, name, features: f })
        .collect();
    let vlad = Vlad { num_neighbors: k, ..Vlad::default() };
    let t = Instant::now();
    let pairs = vlad.candidate_pairs(&inputs)?;
    let elapsed = t.elapsed().as_secs_f64();
    let same = pairs.iter().filter(|p| scene_of[p.first as usize] == scene_of[p.second as usize]).count();
    let again = vlad.candidate_pairs(&inputs)?;
    println!(
        "{} images in {} scenes, k = {k}: {} pairs, {same} within a scene ({:.1} %), {:.2} s; rerun identical: {}",
        inputs.len(),
        args.len(),
        pairs.len(),
        100.0 * same as f64 / pairs.len().max(1) as f64,
        elapsed,
        again == pairs
    );
    Ok(())
}
