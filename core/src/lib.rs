//! gluemap-core: the scene model, geometry, estimators, optimization, stage traits,
//! plugin host and evaluation of the gluemap Structure-from-Motion system.
//!
//! Dependencies point one way: `pipeline → estimators/optim → geometry → scene`;
//! `eval` and `plugin` depend on `scene` only.

pub mod estimators;
pub mod eval;
pub mod geometry;
pub mod matching;
pub mod optim;
pub mod pipeline;
pub mod plugin;
pub mod scene;
