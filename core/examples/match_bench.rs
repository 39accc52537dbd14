//! Times `match_descriptors` on all pairs of a set of real descriptor files.
//!
//! Input: a directory of `*.u8` files, each the row-major uint8 SIFT descriptors (128 bytes per
//! row) of one image, e.g. dumped from a pycolmap database by `core/examples/dump_descriptors.py`.
//!
//! ```text
//! cargo run --release -p gluemap-core --example match_bench -- DIR [KERNEL ...] [--check]
//! ```
//! `--ivf P1,P2,...` also runs the inverted-file search with those probe counts and reports the
//! share of the exact matches it finds (`IVF_LIST_SIZE` overrides the mean list size). `--dump I J FILE` also writes the matches of files I and J (0-based, sorted order) as
//! little-endian u32 pairs, to compare with COLMAP's own `matches` blob.
//! KERNEL: `amx`, `vnni`, `avx2`, `scalar` (default: the detected one). `--check` compares every pair
//! with the first kernel given (slow for scalar).

use std::time::Instant;

use gluemap_core::matching::{
    match_descriptors, match_indexed, Codebook, IndexedDescriptors, IvfOptions, Kernel, PreparedDescriptors,
    SiftMatchingOptions,
};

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
    // `--ivf 4,8,16`: also the inverted-file search with these probe counts (recall against the
    // exact matches of the same kernel).
    let ivf_probes: Option<Vec<usize>> = match args.iter().position(|a| a == "--ivf") {
        Some(p) => Some(
            args.get(p + 1).ok_or("--ivf needs probe counts")?.split(',').map(str::parse).collect::<Result<_, _>>()?,
        ),
        None => None,
    };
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
        if let Some(probes) = &ivf_probes {
            for &num_probes in probes {
                ivf_run(&descriptors, &pairs, &results, kernel, num_probes, &options)?;
            }
        }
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

/// The inverted-file search on the same pairs: the codebook trained as the pipeline trains it
/// (`Codebook::train_on_images`), then recall against the exact `reference`.
fn ivf_run(
    descriptors: &[Vec<u8>],
    pairs: &[(usize, usize)],
    reference: &[Vec<[u32; 2]>],
    kernel: Kernel,
    num_probes: usize,
    options: &SiftMatchingOptions,
) -> Result<(), Box<dyn std::error::Error>> {
    let list_size =
        std::env::var("IVF_LIST_SIZE").ok().and_then(|v| v.parse().ok()).unwrap_or(IvfOptions::default().list_size);
    let ivf = IvfOptions { num_probes, list_size, ..IvfOptions::default() };
    let mean = descriptors.iter().map(|d| d.len() / 128).sum::<usize>() as f64 / descriptors.len() as f64;
    let t = Instant::now();
    let images: Vec<&[u8]> = descriptors.iter().map(Vec::as_slice).collect();
    let book = Codebook::train_on_images(&images, 128, mean, &ivf, 0)?;
    let nlist = book.num_lists();
    let train = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let indexed: Vec<IndexedDescriptors> = descriptors
        .iter()
        .map(|d| IndexedDescriptors::with_kernel(d, 128, &book, num_probes, kernel))
        .collect::<Result<_, _>>()?;
    let index = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let cpu0 = cpu_seconds();
    let results: Vec<Vec<[u32; 2]>> =
        pairs.iter().map(|&(i, j)| match_indexed(&indexed[i], &indexed[j], options)).collect();
    let total = t.elapsed().as_secs_f64();
    let cpu = cpu_seconds().zip(cpu0).map(|(b, a)| b - a).unwrap_or(f64::NAN);
    let (mut found, mut common, mut exact) = (0usize, 0usize, 0usize);
    for (r, e) in results.iter().zip(reference) {
        let set: std::collections::HashSet<&[u32; 2]> = e.iter().collect();
        found += r.len();
        exact += e.len();
        common += r.iter().filter(|m| set.contains(m)).count();
    }
    println!(
        "  ivf {nlist} lists, {num_probes} probes: train {:.0} ms, index {:.0} ms; match {:.3} s total, {:.1} ms/pair, \
         CPU {:.1} ms/pair; {found} matches, {common} of the {exact} exact ({:.2} %)",
        train * 1e3,
        index * 1e3,
        total,
        total * 1e3 / pairs.len() as f64,
        cpu * 1e3 / pairs.len() as f64,
        100.0 * common as f64 / exact.max(1) as f64
    );
    Ok(())
}
