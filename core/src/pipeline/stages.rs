//! Stage traits: the plugin slots of the pipeline (ARCHITECTURE.md, "Plugins").
//!
//! Each learned component of the paper has a slot here and a classical default. Built-in plugins
//! implement these traits directly; dynamic plugins are adapted to them by [`crate::plugin`].
//! The types are deliberately small: later stages extend them as they are built.

use std::path::PathBuf;

use nalgebra::{Matrix3, Vector2};

use crate::scene::{CameraId, ImageId, Rigid3};

pub use crate::optim::loss::RobustLoss;

/// Why a stage failed on some input. Stages return it; the controller decides whether to skip
/// the input (and count it) or stop.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StageError {
    #[error("{path}: {message}")]
    BadInput { path: PathBuf, message: String },
    #[error("{stage}: {message}")]
    Failed { stage: &'static str, message: String },
}

/// A decoded single-channel image, row-major, values in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

/// A keypoint in COLMAP pixel coordinates (see [`crate::scene::camera`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    pub xy: Vector2<f32>,
    pub scale: f32,
    /// Radians.
    pub orientation: f32,
}

/// Features of one image: keypoints and row-major descriptors (`keypoints.len() × dim`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Features {
    pub keypoints: Vec<Keypoint>,
    pub descriptor_dim: usize,
    pub descriptors: Vec<u8>,
}

/// Where an image being extracted comes from: its name in the run (relative to the image
/// folder) and its file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageFile<'a> {
    pub name: &'a str,
    pub path: &'a std::path::Path,
}

/// Slot "feature extractor" (default: SIFT).
pub trait FeatureExtractor: Send + Sync {
    fn name(&self) -> &str;
    fn extract(&self, image: &GrayImage) -> Result<Features, StageError>;
    /// Features of the decoded `image` of `file`; what the pipeline calls. Extractors that read
    /// the file themselves (a learned one, in colour) override it; the default ignores `file`.
    fn extract_file(&self, image: &GrayImage, file: &ImageFile<'_>) -> Result<Features, StageError> {
        let _ = file;
        self.extract(image)
    }
}

/// An unordered image pair, `first < second`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ImagePair {
    pub first: ImageId,
    pub second: ImageId,
}

impl ImagePair {
    /// The pair in canonical order (smaller id first).
    pub fn new(a: ImageId, b: ImageId) -> Self {
        if a <= b {
            Self { first: a, second: b }
        } else {
            Self { first: b, second: a }
        }
    }
}

/// What a retriever sees of an image.
#[derive(Debug, Clone, PartialEq)]
pub struct RetrievalInput<'a> {
    pub image_id: ImageId,
    pub name: &'a str,
    pub features: &'a Features,
}

/// Slot "retriever" (default: exhaustive below N images, else a global descriptor learned from
/// the collection, kNN).
pub trait Retriever: Send + Sync {
    fn name(&self) -> &str;
    fn candidate_pairs(&self, images: &[RetrievalInput<'_>]) -> Result<Vec<ImagePair>, StageError>;
}

/// A verified two-view relation between a pair, as the pair scorer sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct PairEvidence {
    pub pair: ImagePair,
    pub num_matches: usize,
    pub num_inliers: usize,
    pub cam2_from_cam1: Option<Rigid3>,
    pub fundamental: Option<Matrix3<f64>>,
    /// The two images' names (relative to the image folder; empty when unknown): a learned
    /// scorer reads the pixels.
    pub names: [String; 2],
}

/// Slot "pair scorer" (Doppelganger filter; default: a geometric score). Scores lie in [0, 1];
/// the view graph keeps edges above a dynamic threshold (paper §3.1).
pub trait PairScorer: Send + Sync {
    fn name(&self) -> &str;
    fn score(&self, evidence: &[PairEvidence]) -> Result<Vec<f64>, StageError>;
}

/// A star: a centre image and its neighbours (centre first), paper §3.2.
#[derive(Debug, Clone, PartialEq)]
pub struct Star {
    pub members: Vec<ImageId>,
}

impl Star {
    /// The centre image; None for an empty star.
    pub fn center(&self) -> Option<ImageId> {
        self.members.first().copied()
    }
}

/// One member of a local reconstruction, in the star centre's camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct StarMember {
    pub image_id: ImageId,
    pub camera_id: CameraId,
    /// `cam_from_star`: the member's pose in the frame of the star's centre camera (up to the
    /// star's unknown scale).
    pub cam_from_star: Rigid3,
    /// Estimated focal length in pixels of the original image.
    pub focal_length: f64,
    /// Overlap weight with the centre, in [0, 1] (covisibility, paper §3.2).
    pub overlap: f64,
    /// Median triangulation angle (degrees) between this member and the centre over the
    /// star's points, when the reconstructor knows it (similarity averaging gates and weights
    /// baselines by it, paper §3.3 / reference-notes.md §11.4).
    pub triangulation_angle_deg: Option<f64>,
    /// Optional dense depth (row-major, `depth_width × depth_height`, 0 = unknown), with confidence.
    pub depth: Option<DepthMap>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    pub width: u32,
    pub height: u32,
    pub depth: Vec<f32>,
    pub confidence: Vec<f32>,
}

/// The output of a local reconstructor for one star.
#[derive(Debug, Clone, PartialEq)]
pub struct StarReconstruction {
    pub star: Star,
    pub members: Vec<StarMember>,
}

/// Slot "local reconstructor" (the feedforward backend; default: classical two-view + local BA).
pub trait LocalReconstructor: Send + Sync {
    fn name(&self) -> &str;
    fn reconstruct(&self, star: &Star) -> Result<StarReconstruction, StageError>;
    /// Whether the stars are built at the correspondence graph's intrinsics (a reconstructor that
    /// triangulates the verified pairs with the cameras' focal lengths, as `classical` does),
    /// rather than at intrinsics it estimates itself (a feedforward network). Only then does a
    /// focal length the global refinement corrects change the stars, and the pipeline's second
    /// pass (`[bundle_adjustment] second_pass_min_focal_change`) rebuild them. Default: false.
    fn uses_graph_intrinsics(&self) -> bool {
        false
    }
}

/// A 2D track across the members of a star: per image, a point in COLMAP pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Track2D {
    pub observations: Vec<(ImageId, Vector2<f64>)>,
}

/// Slot "tracker" (deep tracks; default: none).
pub trait Tracker: Send + Sync {
    fn name(&self) -> &str;
    fn track(&self, star: &Star) -> Result<Vec<Track2D>, StageError>;
}
