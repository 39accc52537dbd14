//! The scene model: cameras, poses, images, rigs and frames, 3D points, reconstructions.
//!
//! Types mirror COLMAP 4.x so models convert losslessly; see [`camera`] for the pixel
//! convention used throughout gluemap.

pub mod camera;
pub mod camera_model;
pub mod correspondence_graph;
pub mod image;
pub mod point3d;
pub mod projection;
pub mod reconstruction;
pub mod rig;
pub mod rigid3;

pub use camera::{index_from_pixel, pixel_center_from_index, Camera, CameraId};
pub use camera_model::{CameraModelError, CameraModelId, ALL_CAMERA_MODELS};
pub use correspondence_graph::{CorrespondenceGraph, GraphImage, PairGeometry};
pub use image::{Image, ImageId, Point2D, Point2DIdx};
pub use point3d::{Point3D, Point3DId, TrackElement};
pub use projection::{ParamJacobian, UndistortError, MAX_NUM_PARAMS};
pub use reconstruction::{ConsistencyError, Reconstruction};
pub use rig::{DataId, Frame, FrameId, Rig, RigId, SensorId, SensorType};
pub use rigid3::{Rigid3, Sim3};
