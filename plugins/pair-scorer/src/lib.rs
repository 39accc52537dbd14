//! Geometric pair scorer (slot `gluemap_core::pipeline::stages::PairScorer`): a score in [0, 1]
//! from the inlier count and inlier ratio of a verified pair, the CPU stand-in for Doppelgangers++.
