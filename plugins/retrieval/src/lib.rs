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
