//! Times `match_descriptors` on all pairs of a set of real descriptor files.
//!
//! Input: a directory of `*.u8` files, each the row-major uint8 SIFT descriptors (128 bytes per
//! row) of one image, e.g. dumped from a pycolmap database by `core/examples/dump_descriptors.py`.
//!
//! ```text
//! cargo run --release -p gluemap-core --example match_bench -- DIR [KERNEL ...] [--check]
//! ```
//! KERNEL: `vnni`, `avx2`, `scalar` (default: the detected one). `--check` compares every pair
//! with the first kernel given (slow for scalar).

use std::time::Instant;

use gluemap_core::matching::{match_descriptors, Kernel, PreparedDescriptors, SiftMatchingOptions};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = args.first().ok_or("usage: match_bench DIR [vnni|avx2|scalar ...] [--check] [--pairs N]")?;
    let check = args.iter().any(|a| a == "--check");
    let max_pairs: usize = match args.iter().position(|a| a == "--pairs") {
        Some(p) => args.get(p + 1).ok_or("--pairs needs a number")?.parse()?,
        None => usize::MAX,
    };
    let mut kernels: Vec<Kernel> = args
        .iter()
        .skip(1)
        .filter_map(|a| match a.as_str() {
            "vnni" => Some(Kernel::Avx512Vnni),
            "avx2" => Some(Kernel::Avx2),
            "scalar" => Some(Kernel::Scalar),
            _ => None,
        })
        .collect();
    if kernels.is_empty() {
        kernels.push(Kernel::detect());
    }
    let mut files: Vec<_> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "u8"))
        .collect();
    files.sort();
    let descriptors: Vec<Vec<u8>> = files.iter().map(std::fs::read).collect::<Result<_, _>>()?;
    let pairs: Vec<(usize, usize)> =
        (0..files.len()).flat_map(|i| (i + 1..files.len()).map(move |j| (i, j))).take(max_pairs).collect();
    let options = SiftMatchingOptions::default();
    println!("{} images, {} pairs, {} threads", files.len(), pairs.len(), rayon::current_num_threads());
    let mut first: Option<Vec<Vec<[u32; 2]>>> = None;
    for kernel in kernels {
        let t = Instant::now();
        let prepared: Vec<PreparedDescriptors> =
            descriptors.iter().map(|d| PreparedDescriptors::with_kernel(d, 128, kernel)).collect::<Result<_, _>>()?;
        let prep = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let mut results = Vec::with_capacity(pairs.len());
        let mut madds = 0f64;
        for &(i, j) in &pairs {
            results.push(match_descriptors(&prepared[i], &prepared[j], &options));
            madds += (prepared[i].len() * prepared[j].len() * 128) as f64;
        }
        let total = t.elapsed().as_secs_f64();
        let n_matches: usize = results.iter().map(Vec::len).sum();
        println!(
            "{kernel:?}: prepare {:.1} ms total; match {:.3} s total, {:.1} ms/pair, {:.1} G multiply-adds/s; {n_matches} matches",
            prep * 1e3,
            total,
            total * 1e3 / pairs.len() as f64,
            madds / total / 1e9
        );
        match &first {
            None => first = Some(results),
            Some(reference) if check => {
                let same = reference.iter().zip(&results).filter(|(a, b)| a == b).count();
                println!("  identical to the first kernel on {same}/{} pairs", pairs.len());
            }
            Some(_) => {}
        }
    }
    Ok(())
}
