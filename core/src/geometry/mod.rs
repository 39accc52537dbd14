//! Multi-view geometry: minimal solvers (essential, fundamental, homography, absolute pose),
//! RANSAC, triangulation and two-view geometry estimation (COLMAP's configuration decision).
//!
//! Everything here is written for gluemap (no external geometry crate); see `README.md` in this
//! folder for the decisions and measured timings.

pub mod absolute_pose;
pub mod config;
pub mod epipolar_polish;
pub mod essential;
pub mod fundamental;
pub mod homography;
pub mod linear;
pub mod p3p;
pub mod poly;
pub mod ransac;
pub mod relative_pose;
pub mod sampson;
pub mod sampson_refine;
pub mod translation;
pub mod triangulation;
pub mod two_view;

#[cfg(test)]
pub(crate) mod test_util;

pub use absolute_pose::{estimate_absolute_pose, AbsolutePose, AbsolutePoseError, AbsolutePoseOptions};
pub use config::TwoViewGeometryConfig;
pub use ransac::{Estimator, Ransac, RansacOptions, RansacReport};
pub use relative_pose::{relative_pose_from_fundamental, RelativePose};
pub use triangulation::{TriangulationChecks, TriangulationFailure};
pub use two_view::{estimate_two_view_geometry, TwoViewGeometry, TwoViewGeometryOptions};
