//! gluemap-interop: COLMAP sparse models (binary and text, 3.x and 4.x layouts),
//! the COLMAP database, and PLY export. Depends on `gluemap-core`'s scene types only.

pub mod database;
pub mod images;
pub mod model;
pub mod nerfstudio;
pub mod ply;
pub mod replace_dir;
pub mod undistort;
pub use replace_dir::replace_dir;
