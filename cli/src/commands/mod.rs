pub mod bundle_adjust;
pub mod config;
pub mod db;
pub mod eval;
pub mod merge_stars;
pub mod model;
pub mod plugins;
pub mod run;
