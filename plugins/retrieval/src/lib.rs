//! Retriever plugins (slot `gluemap_core::pipeline::stages::Retriever`): exhaustive pairs up to N
//! images, a sequential window for video, and above N a VLAD global descriptor learned from the
//! collection's own SIFT descriptors with k nearest neighbours.
//!
//! * [`Exhaustive`]: every pair (COLMAP's `ExhaustivePairGenerator`).
//! * [`Sequential`]: a window over the images in name order (COLMAP's `SequentialPairGenerator`).
//! * [`Vlad`]: VLAD (Jégou et al. 2010; intra-normalisation from Arandjelović & Zisserman 2013,
//!   "All about VLAD") on a k-means vocabulary trained on the collection, kNN by dot product.
//! * [`Auto`]: exhaustive up to `max_exhaustive_images`, VLAD above.
//!
//! Every retriever returns canonical pairs (`first < second`), deduplicated and sorted.

mod auto;
mod exhaustive;
pub mod kmeans;
mod sequential;
mod vlad;

pub use auto::Auto;
pub use exhaustive::Exhaustive;
pub use sequential::Sequential;
pub use vlad::{Vlad, VladEncoder};

use gluemap_core::pipeline::stages::{ImagePair, StageError};

/// Sorts and deduplicates pairs, dropping self-pairs.
pub(crate) fn canonical(mut pairs: Vec<ImagePair>) -> Vec<ImagePair> {
    pairs.retain(|p| p.first != p.second);
    pairs.sort_unstable();
    pairs.dedup();
    pairs
}

pub(crate) fn failed(message: String) -> StageError {
    StageError::Failed { stage: "retrieval", message }
}

/// Registers the built-in retrievers (idempotent): `auto`, `exhaustive`, `vlad`, `sequential`,
/// configured from `[retrieval]` (and `[run] seed` for the vocabulary).
pub fn register_builtin() {
    use gluemap_core::plugin::{register_builtin, BuiltinFactory, BuiltinPlugin};
    register_builtin(BuiltinPlugin {
        name: "auto",
        description: "exhaustive up to [retrieval] exhaustive_max_images images, VLAD kNN above",
        factory: BuiltinFactory::Retriever(|cfg| {
            Ok(Box::new(Auto { max_exhaustive_images: cfg.retrieval.exhaustive_max_images as usize, vlad: vlad_of(cfg) }))
        }),
    });
    register_builtin(BuiltinPlugin {
        name: "exhaustive",
        description: "every image pair (COLMAP's exhaustive matching)",
        factory: BuiltinFactory::Retriever(|_| Ok(Box::new(Exhaustive))),
    });
    register_builtin(BuiltinPlugin {
        name: "vlad",
        description: "VLAD global descriptor trained on the collection's SIFT, kNN",
        factory: BuiltinFactory::Retriever(|cfg| Ok(Box::new(vlad_of(cfg)))),
    });
    register_builtin(BuiltinPlugin {
        name: "sequential",
        description: "a window of [retrieval] sequential_window images in name order (COLMAP's sequential matching)",
        factory: BuiltinFactory::Retriever(|cfg| {
            if cfg.retrieval.sequential_window == 0 {
                return Err(gluemap_core::plugin::PluginError::BadOption(
                    "[retrieval] sequential_window must be at least 1".into(),
                ));
            }
            Ok(Box::new(Sequential { overlap: cfg.retrieval.sequential_window as usize, ..Sequential::default() }))
        }),
    });
}

fn vlad_of(cfg: &gluemap_core::pipeline::config::PipelineConfig) -> Vlad {
    Vlad { num_neighbors: cfg.retrieval.num_neighbors.max(1) as usize, seed: cfg.run.seed, ..Vlad::default() }
}
