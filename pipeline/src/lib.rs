//! The gluemap controller: `gluemap --config pipeline.toml` is [`controller::run`]. The stage
//! functions it runs are the library behind the standalone commands too (`gluemap features`
//! is [`features::extract_features`], `gluemap match` is [`matching::match_and_verify`],
//! `gluemap merge-stars` reads and writes its files with [`star_files`]), so there is one code
//! path (as COLMAP's `exe/` wraps its `controllers/`).
//!
//! Plugins are resolved by name through `gluemap_core::plugin::PluginRegistry`; the program
//! that links the plugin crates registers them first (the CLI does it at start-up), so no
//! stage knows which plugin fills its slot.

pub mod cache;
pub mod calibration;
pub mod controller;
pub mod correspondences;
pub mod doctor;
pub mod error;
pub mod export;
pub mod features;
pub mod image_list;
pub mod matching;
pub mod progress;
pub mod refinement;
pub mod report;
pub mod report_html;
pub mod shared_cameras;
pub mod star_depth;
pub mod star_files;
pub mod star_io;
pub mod svg;
pub mod view_graph;
pub mod workers;

pub use controller::{run, validate, RunOptions, STAGES};
pub use error::PipelineError;
