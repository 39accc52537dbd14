//! The pipeline's core types: the config schema and the stage traits (the plugin slots). The
//! controller that runs the stages is the `gluemap-pipeline` crate (it needs the COLMAP
//! database and models of `gluemap-interop`).

pub mod config;
pub mod stages;
