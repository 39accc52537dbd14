//! Estimators of the global mapping stage (paper §3.3, reference-notes.md §10–§11): intrinsics
//! averaging, rotation averaging, similarity averaging with one scale per star, their
//! maximum-spanning-tree initialisations, and the merge of local star reconstructions into
//! global models ([`motion_averaging::merge_stars`]).
//!
//! Everything here works on in-memory types ([`star::StarSet`]); file formats live with the
//! command line (`gluemap merge-stars`, docs/merge-stars.md).
//!
//! Conventions (reference-notes.md §0): a global rotation `R_i` is *cam-from-world*, a centre
//! `c_i` is in world coordinates and `t_i = −R_i c_i`. A relative rotation of the edge `i → j`
//! is `R_ij = R_j R_iᵀ` (`cam_j_from_cam_i`). Star-local units are `s_l ×` global units.

pub mod covisibility;
pub mod deep_tracks;
pub mod global_refinement;
pub mod graph;
pub mod image_registration;
pub mod intrinsics_averaging;
#[cfg(test)]
mod merge_tests;
pub mod motion_averaging;
pub mod mst;
pub mod rotation_averaging;
pub mod similarity_averaging;
pub mod sparse_spd;
pub mod star;
pub mod star_simulation;
pub mod track_mixing;
pub mod tracks;
pub mod view_graph;
pub mod view_graph_calibration;
pub mod virtual_tracks;

pub use intrinsics_averaging::{average_intrinsics, AveragedIntrinsics, IntrinsicsMode, IntrinsicsSample};
pub use motion_averaging::{merge_stars, MergeOptions, MergeResult, MergedComponent};
pub use rotation_averaging::{average_rotations, RelativeRotation, RotationAveragingOptions, RotationAveragingResult};
pub use similarity_averaging::{
    average_similarities, ScaledBaseline, SimilarityAveragingOptions, SimilarityAveragingResult, StarScaleInit,
};
pub use star::{LocalStar, StarImage, StarSet, StarView};
pub use star_simulation::{simulate_stars, SimulatedStars, StarSimulationOptions};

/// Why an estimator could not run on its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimatorError {
    /// The input is malformed (names the star / image / edge and the problem).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A linear solve failed (not positive definite, out of memory, no convergence).
    #[error("linear solver failed: {0}")]
    Solver(String),
}
