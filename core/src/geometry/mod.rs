//! Multi-view geometry: minimal solvers (essential, fundamental, homography, absolute pose),
//! RANSAC, triangulation and two-view geometry estimation (COLMAP's configuration decision).
