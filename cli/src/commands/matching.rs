//! `gluemap match --database DB`: candidate pairs, SIFT matching and geometric verification into
//! the COLMAP database's `matches` and `two_view_geometries` tables (as pycolmap 4.2.1's
//! `match_exhaustive` / `match_sequential` write them) — a thin wrapper over the pipeline's
//! `matching` stage (`gluemap_pipeline::matching`).
//!
//! * Pairs come from a retriever plugin (`--pairs exhaustive | sequential | retrieval`, or any
//!   retriever by name with `--retriever`, including a `.so` from `--load`: the pipeline's registry).
//! * Descriptors are prepared once per image ([`PreparedDescriptors`]) and matched with COLMAP's
//!   `SiftMatchingOptions` defaults (ratio 0.8, distance 0.7, cross check, ≤ 32768 matches).
//! * Verification: [`estimate_two_view_geometry`] with pycolmap's `TwoViewGeometryOptions()`
//!   defaults plus gluemap's robust polish of the stored `F` / `E` (`--no-polish`: COLMAP's models
//!   exactly), and the two images' cameras from the database; RANSAC is seeded per pair with
//!   `seed ⊕ pair_id`, so results do not depend on the thread schedule.
//! * Like COLMAP, every processed pair gets a `matches` row and a `two_view_geometries` row
//!   (possibly empty, `DEGENERATE`). Pairs that already have both rows are skipped (resumable);
//!   a pair with matches but no geometry is verified from its stored matches. Rows are written
//!   in one transaction per batch of pairs.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, ValueEnum};
use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::plugin::PluginRegistry;
use gluemap_interop::database::Database;
use gluemap_pipeline::matching::{candidate_pairs, match_and_verify, DescriptorSearch, MatchingOptions};
use gluemap_pipeline::progress::Progress;

use crate::commands::features::pipeline_error;
use crate::exit::{CliError, InputContext};

#[derive(Args, Debug)]
pub struct MatchArgs {
    /// COLMAP database with features (from `gluemap features` or COLMAP).
    #[arg(long, value_name = "DB")]
    database: PathBuf,
    /// How candidate pairs are chosen.
    #[arg(long, value_enum, default_value_t = PairMode::Exhaustive)]
    pairs: PairMode,
    /// Sequential: each image is paired with the next `overlap` images (by name order).
    #[arg(long, default_value_t = 10)]
    overlap: usize,
    /// Retrieval (exhaustive up to 100 images, VLAD kNN above): neighbours per image.
    #[arg(long, default_value_t = 100)]
    num_neighbors: usize,
    /// A retriever by name instead of `--pairs`: any built-in (`gluemap plugins list`) or one from
    /// `--load` (created with its default options).
    #[arg(long, value_name = "NAME")]
    retriever: Option<String>,
    /// Plugin libraries (.so) to load, as `[plugins] load` in a pipeline config (repeatable).
    #[arg(long, value_name = "SO")]
    load: Vec<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Seed of every random choice (RANSAC sampling, retrieval vocabulary).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Store the LO-RANSAC F and E exactly as COLMAP does, without gluemap's robust polish
    /// (Cauchy IRLS on the Sampson errors, core/src/geometry/epipolar_polish.rs).
    #[arg(long)]
    no_polish: bool,
    /// Descriptor search: `exact` compares every descriptor pair (COLMAP's brute-force matcher,
    /// bit for bit); `ivf` only the candidates of an inverted file trained on this database
    /// (~99 % of the exact matches, several times faster; COLMAP's default matcher is an
    /// inverted file too). As `[matching] search`.
    #[arg(long, value_enum, default_value_t = SearchMode::Exact)]
    search: SearchMode,
    /// `--search ivf`: mean descriptors per list (`[matching] ivf_list_size`).
    #[arg(long, default_value_t = 64)]
    ivf_list_size: u32,
    /// `--search ivf`: lists each descriptor probes (`[matching] ivf_num_probes`).
    #[arg(long, default_value_t = 10)]
    ivf_probes: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SearchMode {
    Exact,
    Ivf,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PairMode {
    Exhaustive,
    Sequential,
    Retrieval,
}

pub fn run(args: MatchArgs) -> Result<(), CliError> {
    let start = Instant::now();
    if !args.database.is_file() {
        return Err(CliError::input(anyhow::anyhow!("--database {}: no such file", args.database.display())));
    }
    let db = Database::open(&args.database).bad_input()?;
    let current = db.schema().is_current();
    let version = db.version();
    db.close().failed()?;
    if !current {
        return Err(CliError::input(anyhow::anyhow!(
            "{}: the database has the {} schema; convert it first with `gluemap db import`",
            args.database.display(),
            version
        )));
    }
    let mut cfg = PipelineConfig::default();
    cfg.run.seed = args.seed;
    let name = match args.pairs {
        PairMode::Exhaustive => "exhaustive",
        PairMode::Sequential => {
            if args.overlap == 0 {
                return Err(CliError::usage("--overlap must be at least 1"));
            }
            cfg.retrieval.sequential_window = args.overlap as u32;
            "sequential"
        }
        PairMode::Retrieval => {
            if args.num_neighbors == 0 {
                return Err(CliError::usage("--num-neighbors must be at least 1"));
            }
            cfg.retrieval.num_neighbors = args.num_neighbors as u32;
            "auto"
        }
    };
    let registry = PluginRegistry::with_dynamic(&args.load, std::path::Path::new(".")).bad_input()?;
    let name = args.retriever.as_deref().unwrap_or(name);
    let retriever = registry.create_retriever(name, &cfg).bad_input()?;
    let threads =
        args.threads.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).max(1);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().failed()?;
    let search = match args.search {
        SearchMode::Exact => "exact",
        SearchMode::Ivf => "ivf",
    };
    let search = DescriptorSearch::from_config(search, args.ivf_list_size, args.ivf_probes)
        .map_err(|e| CliError::usage(&format!("--search: {e}")))?;
    let mut options = MatchingOptions { seed: args.seed, search, ..MatchingOptions::default() };
    if args.no_polish {
        options.geometry.polish = None;
    }
    let summary = pool
        .install(|| {
            let db = Database::open(&args.database).map_err(|e| gluemap_pipeline::PipelineError::bad(e.to_string()))?;
            let candidates = candidate_pairs(&db, retriever.as_ref(), None)?;
            let summary = match_and_verify(&db, &candidates, &options, &Progress::default())?;
            db.close().map_err(|e| gluemap_pipeline::PipelineError::failed("matching", e))?;
            Ok(summary)
        })
        .map_err(pipeline_error)?;
    tracing::info!(
        "match: {} pairs processed with the {} kernel, {} search ({} verified, {} inlier matches), {} already in the database; {:.1} s",
        summary.processed,
        summary.kernel,
        summary.search,
        summary.verified,
        summary.inlier_matches,
        summary.already_in_database,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
