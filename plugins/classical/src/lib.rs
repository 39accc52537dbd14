//! `gluemap-classical`: the classical local reconstructor, the CPU default of the
//! "local reconstructor" slot (ARCHITECTURE.md, "Plugins").
//!
//! A star (a centre image and up to ~25 neighbours, paper §3.2) is reconstructed in the
//! centre camera's frame from the front end's verified two-view geometries
//! ([`gluemap_core::scene::CorrespondenceGraph`]), without re-estimating what they give:
//!
//! 1. **Tracks** ([`tracks`]): the star's points are the centre keypoints matched (verified
//!    inliers) to members; a point's track is its matches in the members.
//! 2. **Initial pair, registration, triangulation** ([`incremental`]): the member with the best
//!    inliers × triangulation-angle score gets the verified relative pose (unit baseline); the
//!    centre keypoints it sees are triangulated; the other members are registered by P3P
//!    LO-RANSAC from 2D–3D correspondences through the centre keypoints (most correspondences
//!    first), each followed by multi-view triangulation of the new points.
//! 3. **Local BA** ([`local_ba`]): centre pose constant, Huber loss, intrinsics constant by
//!    default; then observations with large reprojection errors are removed.
//! 4. **Outputs** ([`reconstructor`]): poses, focal lengths, overlaps and median triangulation
//!    angles per member (formulas there).
//!
//! Everything is deterministic: RANSAC seeds come from the options' seed and the image ids, and
//! the BA runs single-threaded by default ([`ClassicalOptions::deterministic_ba`]).

pub mod error;
pub mod incremental;
pub mod local_ba;
pub mod options;
pub mod reconstructor;
pub mod registration;
pub mod synthetic;
pub(crate) mod tracks;

#[cfg(test)]
mod tests;

pub use error::StarError;
pub use incremental::RegistrationMethod;
pub use local_ba::LocalBaReport;
pub use options::ClassicalOptions;
pub use reconstructor::{ClassicalReconstructor, StarStats};
pub use registration::register;
