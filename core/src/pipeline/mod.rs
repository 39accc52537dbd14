//! The pipeline: config schema, stage traits, and the controller that runs the stages.

pub mod config;
pub mod controller;
pub mod stages;
