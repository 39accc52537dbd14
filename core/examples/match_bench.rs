//! Times `match_descriptors` on all pairs of a set of real descriptor files.
//!
//! Input: a directory of `*.u8` files, each the row-major uint8 SIFT descriptors (128 bytes per
//! row) of one image, e.g. dumped from a pycolmap database by `core/examples/dump_descriptors.py`.
//!
//! ```text
//! cargo run --release -p gluemap-core --example match_bench -- DIR [KERNEL ...] [--check]
//! ```
//! `--dump I J FILE` also writes the matches of files I and J (0-based, sorted order) as
//! little-endian u32 pairs, to compare with COLMAP's own `matches` blob.
//! KERNEL: `amx`, `vnni`, `avx2`, `scalar` (default: the detected one). `--check` compares every pair
//! with the first kernel given (slow for scalar).

use std::time::Instant;

use gluemap_core::matching::{match_descriptors, Kernel, PreparedDescriptors, SiftMatchingOptions};

/// User + system CPU seconds of this process (all threads), from /proc/self/stat (Linux).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = args.first().ok_or("usage: match_bench DIR [amx|vnni|avx2|scalar ...] [--check] [--pairs N]")?;
    let check = args.iter().any(|a| a == "--check");
    let max_pairs: usize = match args.iter().position(|a| a == "--pairs") {
        Some(p) => args.get(p + 1).ok_or("--pairs needs a number")?.parse()?,
        None => usize::MAX,
    };
    let mut kernels: Vec<Kernel> = args
        .iter()
        .skip(1)
        .take_while(|a| *a != "--dump")
        .filter_map(|a| match a.as_str() {
            "vnni" => Some(Kernel::Avx512Vnni),
            "amx" => Some(Kernel::Amx),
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
    if let Some(p) = args.iter().position(|a| a == "--dump") {
        let (i, j): (usize, usize) = (args[p + 1].parse()?, args[p + 2].parse()?);
        let a = PreparedDescriptors::new(&descriptors[i], 128)?;
        let b = PreparedDescriptors::new(&descriptors[j], 128)?;
        let bytes: Vec<u8> =
            match_descriptors(&a, &b, &options).iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&args[p + 3], bytes)?;
    }
    println!("{} images, {} pairs, {} threads", files.len(), pairs.len(), rayon::current_num_threads());
    let mut first: Option<Vec<Vec<[u32; 2]>>> = None;
    for kernel in kernels {
        let t = Instant::now();
        let prepared: Vec<PreparedDescriptors> =
            descriptors.iter().map(|d| PreparedDescriptors::with_kernel(d, 128, kernel)).collect::<Result<_, _>>()?;
        let prep = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let cpu0 = cpu_seconds();
        let mut results = Vec::with_capacity(pairs.len());
        let mut madds = 0f64;
        for &(i, j) in &pairs {
            results.push(match_descriptors(&prepared[i], &prepared[j], &options));
            madds += (prepared[i].len() * prepared[j].len() * 128) as f64;
        }
        let total = t.elapsed().as_secs_f64();
        let cpu = cpu_seconds().zip(cpu0).map(|(b, a)| b - a).unwrap_or(f64::NAN);
        let n_matches: usize = results.iter().map(Vec::len).sum();
        println!(
            "{kernel:?}: prepare {:.1} ms total; match {:.3} s total, {:.1} ms/pair, \
             {:.1} G multiply-adds/s; CPU {:.1} ms/pair; {n_matches} matches",
            prep * 1e3,
            total,
            total * 1e3 / pairs.len() as f64,
            madds / total / 1e9,
            cpu * 1e3 / pairs.len() as f64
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
