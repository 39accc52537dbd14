//! SIFT feature extractor: Lowe's detector and descriptor with COLMAP's (VLFeat's) defaults,
//! a built-in plugin of the feature-extractor slot (`gluemap_core::pipeline::stages::FeatureExtractor`).
