//! The pipeline configuration: one TOML file, a section per stage, a documented default for
//! every key ([`KEY_DOCS`]), unknown keys rejected with the file, line and column, and
//! `section.key=value` overrides from the command line.
//!
//! Relative paths in the file are relative to the file's directory ([`PipelineConfig::base_dir`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}:{column}: {message}")]
    Parse { path: PathBuf, line: usize, column: usize, message: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("bad override '--set {assignment}': {message}")]
    Override { assignment: String, message: String },
}

/// `[run]`: what to reconstruct and where to write it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub images: PathBuf,
    pub output: PathBuf,
    pub database: PathBuf,
    /// How the imported database's focal lengths with `prior_focal_length = 1` are used:
    /// `prior` (a starting value, calibrated and refined like EXIF focal lengths, as COLMAP's
    /// mappers do) or `known` (held fixed like `[features] camera_params`).
    pub database_intrinsics: String,
    pub masks: PathBuf,
    pub ground_truth: PathBuf,
    pub seed: u64,
    pub threads: usize,
    pub write_text: bool,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            images: PathBuf::new(),
            output: PathBuf::new(),
            database: PathBuf::new(),
            database_intrinsics: "prior".into(),
            masks: PathBuf::new(),
            ground_truth: PathBuf::new(),
            seed: 0,
            threads: 0,
            write_text: false,
        }
    }
}

/// `[features]`: keypoints and descriptors (COLMAP's SIFT defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeaturesConfig {
    pub extractor: String,
    pub max_image_size: u32,
    pub max_num_features: u32,
    pub first_octave: i32,
    pub num_octave_levels: u32,
    pub peak_threshold: f64,
    pub edge_threshold: f64,
    pub max_num_orientations: u32,
    pub camera_model: String,
    pub camera_params: String,
    pub intrinsics_mode: String,
    /// Extractor-specific options, passed to a plugin extractor unchanged (the built-in SIFT
    /// reads the keys above).
    pub options: toml::Table,
}

impl Default for FeaturesConfig {
    fn default() -> Self {
        Self {
            extractor: "sift".into(),
            max_image_size: 3200,
            max_num_features: 8192,
            first_octave: -1,
            num_octave_levels: 3,
            peak_threshold: 0.02 / 3.0,
            edge_threshold: 10.0,
            max_num_orientations: 2,
            camera_model: "SIMPLE_RADIAL".into(),
            camera_params: String::new(),
            intrinsics_mode: "shared".into(),
            options: toml::Table::new(),
        }
    }
}

/// `[matching]`: descriptor matching and geometric verification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatchingConfig {
    pub max_ratio: f64,
    pub max_distance: f64,
    pub cross_check: bool,
    pub min_num_inliers: u32,
    pub polish: bool,
    /// `exact` (every descriptor pair, COLMAP's brute-force matcher) or `ivf` (inverted-file
    /// candidates, as COLMAP's default FAISS matcher; core/src/matching/ivf.rs).
    pub search: String,
    /// `ivf`: mean descriptors per list of the codebook.
    pub ivf_list_size: u32,
    /// `ivf`: lists probed per descriptor.
    pub ivf_num_probes: u32,
}

impl Default for MatchingConfig {
    fn default() -> Self {
        Self {
            max_ratio: 0.8,
            max_distance: 0.7,
            cross_check: true,
            min_num_inliers: 15,
            polish: true,
            search: "exact".into(),
            ivf_list_size: 64,
            ivf_num_probes: 10,
        }
    }
}

/// `[retrieval]`: candidate pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RetrievalConfig {
    pub retriever: String,
    pub exhaustive_max_images: u32,
    pub num_neighbors: u32,
    pub sequential: bool,
    pub sequential_window: u32,
    /// Options of a plugin retriever (passed to it as its config table).
    pub options: toml::Table,
}

impl Default for RetrievalConfig {
    fn default() -> Self {
        Self {
            retriever: "auto".into(),
            exhaustive_max_images: 100,
            num_neighbors: 100,
            sequential: false,
            sequential_window: 30,
            options: toml::Table::new(),
        }
    }
}

/// `[pair_scoring]`: the Doppelganger filter and the dynamic threshold of the view graph (paper §3.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PairScoringConfig {
    pub scorer: String,
    pub weights: PathBuf,
    pub initial_threshold: f64,
    pub min_threshold: f64,
    pub threshold_step: f64,
    /// Options of a plugin pair scorer (passed to it as its config table).
    pub options: toml::Table,
}

impl Default for PairScoringConfig {
    fn default() -> Self {
        Self {
            scorer: "geometric".into(),
            weights: PathBuf::new(),
            initial_threshold: 0.8,
            min_threshold: 0.2,
            threshold_step: 0.1,
            options: toml::Table::new(),
        }
    }
}

/// `[view_graph]`: stars.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViewGraphConfig {
    pub max_neighbors: u32,
    /// Images whose cameras are equal in everything the database stores (model, size, every
    /// parameter, the prior flag) share one camera (`pipeline::shared_cameras`): COLMAP gives every
    /// image its own camera by default.
    pub merge_identical_cameras: bool,
    /// View-graph calibration: focal lengths of cameras without a prior from the verified
    /// fundamental matrices, then the relative poses re-estimated with them (GLOMAP's
    /// `ViewGraphCalibrator`; `estimators::view_graph_calibration`).
    pub calibrate_focal_lengths: bool,
    /// Re-estimation after calibration: inlier threshold (pixels) of the essential-matrix
    /// LO-RANSAC on the pair's inlier matches (GLOMAP: 1).
    pub relative_pose_max_error_px: f64,
    /// Re-estimation: a pair keeps at least this many inliers or is dropped (GLOMAP: 30).
    pub relative_pose_min_inliers: u32,
    /// Re-estimation: and at least this fraction of its previous inliers (GLOMAP: 0.25).
    pub relative_pose_min_inlier_ratio: f64,
}

impl Default for ViewGraphConfig {
    fn default() -> Self {
        Self {
            max_neighbors: 25,
            merge_identical_cameras: true,
            calibrate_focal_lengths: true,
            relative_pose_max_error_px: 1.0,
            relative_pose_min_inliers: 30,
            relative_pose_min_inlier_ratio: 0.25,
        }
    }
}

/// `[local]`: the local (star) reconstructor — the feedforward backend slot (paper §3.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocalConfig {
    pub backend: String,
    pub weights: PathBuf,
    pub device: String,
    pub tracker: String,
    /// Overlap weights of the star edges: `depth` (forward–backward depth consistency,
    /// `estimators::covisibility`, when the backend returns depth) or `backend` (the
    /// backend's own weights).
    pub covisibility: String,
    pub covisibility_threshold_px: f64,
    pub covisibility_stride: u32,
    /// Virtual points kept per star (from the centre's depth; `estimators::virtual_tracks`).
    pub virtual_points_per_star: u32,
    /// Where stars run: `local` (this process) or `ray` (Ray tasks on a cluster; the Python
    /// backend only). Not part of the stage's cache key: either executor resumes the other's run.
    pub executor: String,
    /// Ray cluster address (`""`: start a local Ray instance; `"auto"`; `"host:port"`).
    pub ray_address: String,
    /// GPUs each Ray star actor holds (1: one GPU per star in flight; 0 for CPU-only clusters).
    pub ray_gpus_per_star: f64,
    /// Ray actors, and stars in flight (0: as many as the cluster's GPUs allow).
    pub ray_workers: u32,
    /// Tracker-specific options, passed to the tracker plugin unchanged.
    pub tracker_options: toml::Table,
    /// Backend-specific options, passed through to the plugin unchanged.
    pub options: toml::Table,
}

/// `[local]` keys that choose where stars run, not what they produce: left out of the local
/// stage's cache key.
pub const LOCAL_EXECUTION_KEYS: &[&str] = &["executor", "ray_address", "ray_gpus_per_star", "ray_workers"];

impl LocalConfig {
    /// The options the backend plugin is created with: `[local.options]`, plus an `executor`
    /// table (`kind = "ray"`, `address`, `gpus_per_star`, `workers`) when `executor = "ray"`.
    pub fn backend_options(&self) -> toml::Table {
        let mut options = self.options.clone();
        if self.executor == "ray" {
            let mut executor = toml::Table::new();
            executor.insert("kind".into(), toml::Value::String("ray".into()));
            executor.insert("address".into(), toml::Value::String(self.ray_address.clone()));
            executor.insert("gpus_per_star".into(), toml::Value::Float(self.ray_gpus_per_star));
            executor.insert("workers".into(), toml::Value::Integer(i64::from(self.ray_workers)));
            options.insert("executor".into(), toml::Value::Table(executor));
        }
        options
    }
}

impl Default for LocalConfig {
    fn default() -> Self {
        Self {
            backend: "classical".into(),
            weights: PathBuf::new(),
            device: "cpu".into(),
            tracker: "none".into(),
            covisibility: "depth".into(),
            covisibility_threshold_px: 4.0,
            covisibility_stride: 2,
            virtual_points_per_star: 100,
            executor: "local".into(),
            ray_address: String::new(),
            ray_gpus_per_star: 1.0,
            ray_workers: 0,
            tracker_options: toml::Table::new(),
            options: toml::Table::new(),
        }
    }
}

/// `[motion_averaging]`: intrinsics, rotation and similarity averaging (paper §3.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionAveragingConfig {
    pub rotation_loss: String,
    pub rotation_loss_scale: f64,
    pub max_rotation_error_deg: f64,
    pub similarity_loss: String,
    pub similarity_loss_scale: f64,
    pub min_triangulation_angle_deg: f64,
    pub min_overlap: f64,
    pub star_scale_init: String,
}

impl Default for MotionAveragingConfig {
    fn default() -> Self {
        Self {
            rotation_loss: "huber".into(),
            rotation_loss_scale: 0.01,
            max_rotation_error_deg: 5.0,
            similarity_loss: "huber".into(),
            similarity_loss_scale: 0.01,
            min_triangulation_angle_deg: 1.0,
            min_overlap: 0.0,
            star_scale_init: "unit".into(),
        }
    }
}

/// `[bundle_adjustment]`: the augmented bundle adjustment (paper §3.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BundleAdjustmentConfig {
    pub loss: String,
    pub loss_scale: f64,
    pub virtual_loss: String,
    pub virtual_loss_scale: f64,
    pub virtual_weight: f64,
    pub virtual_min_angle_deg: f64,
    pub max_iterations: u32,
    pub min_track_length: u32,
    pub refine_focal_length: bool,
    pub refine_principal_point: bool,
    pub refine_extra_params: bool,
    pub principal_point_min_images: u32,
    pub principal_point_min_fov_deg: f64,
    pub principal_point_min_gain: f64,
    pub refine_known_intrinsics: bool,
    pub register_missing_images: bool,
    pub relocalize_images: bool,
    pub second_pass_min_focal_change: f64,
}

impl Default for BundleAdjustmentConfig {
    fn default() -> Self {
        Self {
            loss: "huber".into(),
            loss_scale: 1.0,
            virtual_loss: "arctan".into(),
            virtual_loss_scale: 5f64.sqrt(),
            virtual_weight: 0.01,
            virtual_min_angle_deg: 5.0,
            max_iterations: 50,
            min_track_length: 3,
            refine_focal_length: true,
            refine_principal_point: false,
            refine_extra_params: true,
            principal_point_min_images: 8,
            principal_point_min_fov_deg: 0.0,
            principal_point_min_gain: 0.004,
            refine_known_intrinsics: false,
            register_missing_images: true,
            relocalize_images: true,
            second_pass_min_focal_change: 0.2,
        }
    }
}

/// `[tracks]`: which tracks the augmented bundle adjustment uses, and how they are mixed
/// (paper §3.4, reference-notes.md §18).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TracksConfig {
    /// Any of `sift`, `deep`, `virtual` (`sift` is required).
    #[serde(rename = "use")]
    pub use_tracks: Vec<String>,
    pub deep_snap_radius_px: f64,
    pub min_sift_support: u32,
    pub virtual_global_fraction: f64,
    pub virtual_max_angle_error_deg: f64,
    pub max_virtual_tracks: u32,
    pub virtual_per_pair: bool,
}

impl Default for TracksConfig {
    fn default() -> Self {
        Self {
            use_tracks: vec!["sift".into(), "deep".into(), "virtual".into()],
            deep_snap_radius_px: 1.0,
            min_sift_support: 512,
            virtual_global_fraction: 0.1,
            virtual_max_angle_error_deg: 0.5,
            max_virtual_tracks: 0,
            virtual_per_pair: false,
        }
    }
}

/// The track kinds `[tracks] use` accepts.
pub const TRACK_KINDS: [&str; 3] = ["sift", "deep", "virtual"];

impl TracksConfig {
    /// Whether `kind` is in `use`.
    pub fn uses(&self, kind: &str) -> bool {
        self.use_tracks.iter().any(|k| k == kind)
    }
}

/// `[plugins]`: dynamic plugin libraries to load.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PluginsConfig {
    pub load: Vec<PathBuf>,
}

/// `[export]`: the final models in the formats the next tools read, written at the end of the
/// run (the same code as `gluemap export`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExportConfig {
    /// Any of `undistorted`, `nerfstudio`, `ply` (see [`EXPORT_FORMATS`]).
    pub formats: Vec<String>,
    /// Export the largest this many models (`sparse/0`, `sparse/1`, …); 0: every model.
    pub max_models: u32,
}

impl Default for ExportConfig {
    fn default() -> Self {
        Self { formats: vec![], max_models: 1 }
    }
}

/// The formats `[export] formats` accepts.
pub const EXPORT_FORMATS: [&str; 3] = ["undistorted", "nerfstudio", "ply"];

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    pub run: RunConfig,
    pub features: FeaturesConfig,
    pub matching: MatchingConfig,
    pub retrieval: RetrievalConfig,
    pub pair_scoring: PairScoringConfig,
    pub view_graph: ViewGraphConfig,
    pub local: LocalConfig,
    pub motion_averaging: MotionAveragingConfig,
    pub bundle_adjustment: BundleAdjustmentConfig,
    pub tracks: TracksConfig,
    pub export: ExportConfig,
    pub plugins: PluginsConfig,
    /// Directory of the config file (for relative paths); not part of the file.
    #[serde(skip)]
    pub base_dir: PathBuf,
}

/// Documentation of every key, in file order: `(section, key, doc)`. `gluemap config
/// --print-defaults` prints these; a test checks every key of the schema is documented here.
pub const KEY_DOCS: &[(&str, &str, &str)] = &[
    ("run", "", "What to reconstruct and where to write it."),
    ("run", "images", "Folder of input images (searched recursively; names are paths relative to it)."),
    ("run", "output", "Output folder: database.db, sparse/<k>/, cache/, report.json."),
    ("run", "database", "Existing COLMAP database to import instead of extracting features (empty: extract)."),
    ("run", "database_intrinsics", "Imported cameras with prior_focal_length = 1: prior (their focal length is a starting value, calibrated and refined like an EXIF focal length, as COLMAP's mappers refine it) | known (held fixed, like features.camera_params)."),
    ("run", "masks", "Folder of masks (COLMAP's convention: <masks>/<image name>.png, same size; keypoints on 0 pixels are dropped). Empty: no masks."),
    ("run", "ground_truth", "A COLMAP model of the true cameras (matched by image name): the run scores its models against it (relative-pose AUC@1/3/5, colmap protocol) and reports the result. Empty: no scoring."),
    ("run", "seed", "Seed of every random choice (RANSAC, sampling, noise)."),
    ("run", "threads", "Worker threads; 0 = all cores."),
    ("run", "write_text", "Also write the final models as COLMAP text files."),
    ("features", "", "Keypoints and descriptors (defaults are COLMAP's SIFT defaults)."),
    ("features", "extractor", "Feature-extractor plugin: sift (built in) or the name of a loaded plugin ([plugins] load)."),
    ("features", "max_image_size", "Images are downscaled so their longer side is at most this (keypoints stay in original pixels)."),
    ("features", "max_num_features", "Keep at most this many features per image, by score."),
    ("features", "first_octave", "First octave of the scale space (-1 = upsample the image 2x first)."),
    ("features", "num_octave_levels", "Levels per octave."),
    ("features", "peak_threshold", "Difference-of-Gaussians peak threshold (COLMAP: 0.02 / num_octave_levels)."),
    ("features", "edge_threshold", "Edge-response threshold (ratio of principal curvatures)."),
    ("features", "max_num_orientations", "Orientations per keypoint."),
    ("features", "camera_model", "COLMAP camera model of new cameras (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, ...)."),
    ("features", "camera_params", "Known intrinsics of new cameras, comma-separated in the model's parameter order (COLMAP's camera_params); they stay fixed unless bundle_adjustment.refine_known_intrinsics. Empty: estimate."),
    ("features", "intrinsics_mode", "How images share cameras: shared (one camera per image size) | single | per-folder | per-image."),
    ("features", "options", "Extractor-specific options, passed to a plugin extractor unchanged (the host adds base_dir and images_dir); the built-in sift reads the keys above."),
    ("matching", "", "Descriptor matching and geometric verification (COLMAP's defaults)."),
    ("matching", "max_ratio", "Lowe's ratio test threshold."),
    ("matching", "max_distance", "Maximum descriptor distance (normalized descriptors, angle-like)."),
    ("matching", "cross_check", "Keep only mutual nearest neighbours."),
    ("matching", "min_num_inliers", "Minimum inliers for a verified pair."),
    ("matching", "polish", "Robust polish of the verified F / E (gluemap's step after LO-RANSAC); false = COLMAP's models exactly."),
    ("matching", "search", "Descriptor search: exact (every pair of descriptors, COLMAP's brute-force matcher) | ivf (an inverted file over a codebook trained per run: ~99 % of the exact matches for a fraction of the work, as COLMAP's default FAISS matcher)."),
    ("matching", "ivf_list_size", "ivf: mean descriptors per list (lists = mean descriptors per image / this)."),
    ("matching", "ivf_num_probes", "ivf: lists each descriptor probes (more: closer to exact, slower)."),
    ("retrieval", "", "Candidate image pairs."),
    ("retrieval", "retriever", "Retriever plugin: auto (exhaustive up to exhaustive_max_images, else global-descriptor kNN), exhaustive, sequential, or a plugin name."),
    ("retrieval", "exhaustive_max_images", "auto: match all pairs up to this many images."),
    ("retrieval", "num_neighbors", "Nearest neighbours per image when retrieving."),
    ("retrieval", "sequential", "Input is a video / sequence: add a sliding window of neighbours."),
    ("retrieval", "sequential_window", "Sliding-window size for sequential input."),
    ("retrieval", "options", "Options table of a plugin retriever (from [plugins] load), passed to it as TOML."),
    ("pair_scoring", "", "Doppelganger filter and the view graph's dynamic threshold (paper Sec. 3.1)."),
    ("pair_scoring", "scorer", "Pair-scorer plugin: geometric (CPU, no weights) or a learned one (e.g. doppelgangers++)."),
    ("pair_scoring", "weights", "Weights file of a learned scorer (local path; nothing is downloaded)."),
    ("pair_scoring", "initial_threshold", "Edges with a score above this form the initial view graph."),
    ("pair_scoring", "min_threshold", "The threshold is lowered down to this to connect components."),
    ("pair_scoring", "threshold_step", "Step by which the threshold is lowered."),
    ("pair_scoring", "options", "Options table of a plugin pair scorer (from [plugins] load), passed to it as TOML."),
    ("view_graph", "", "Stars: each image with its best neighbours."),
    ("view_graph", "max_neighbors", "Neighbours per star (paper: 25)."),
    ("view_graph", "merge_identical_cameras", "Images whose cameras are identical in the imported [run] database (model, size, every parameter, prior flag) share one camera in the reconstruction, as [features] intrinsics_mode = shared does for extracted images; COLMAP's extractor gives every image its own camera by default. Cameras the run extracts itself follow [features] intrinsics_mode. The output database keeps its cameras."),
    ("view_graph", "calibrate_focal_lengths", "Estimate the focal length of cameras without a prior from the verified fundamental matrices and re-estimate the relative poses with it (GLOMAP's view-graph calibration)."),
    ("view_graph", "relative_pose_max_error_px", "Inlier threshold (pixels) of the relative-pose re-estimation after calibration."),
    ("view_graph", "relative_pose_min_inliers", "Pairs with fewer inliers after re-estimation are dropped."),
    ("view_graph", "relative_pose_min_inlier_ratio", "Pairs keeping less than this fraction of their inliers after re-estimation are dropped."),
    ("local", "", "Local (star) reconstruction: the feedforward backend slot (paper Sec. 3.2)."),
    ("local", "backend", "Local-reconstructor plugin: classical (CPU, no weights), synthetic (simulated), python (the Python bridge .so from [plugins] load, running the [local.options] adapter; docs/python-bridge.md), or another plugin name."),
    ("local", "weights", "Weights file of a learned backend (local path)."),
    ("local", "device", "Device for learned backends: cpu, cuda, cuda:N."),
    ("local", "tracker", "Deep-track plugin: none (SIFT tracks only), synthetic (simulated from the ground truth of [local.options] scene, a stand-in for VGGSfM) or a plugin name. Its tracks are snapped to SIFT keypoints and merged with the SIFT tracks when [tracks] use has deep."),
    ("local", "covisibility", "Overlap weights of the star edges in motion averaging: depth (forward-backward depth consistency of the backend's depth maps, paper Sec. 3.2; used when the backend returns depth) or backend (the backend's own weights)."),
    ("local", "covisibility_threshold_px", "Round-trip threshold of the depth-consistency test, in pixels of the depth map (paper: 4 at 518 px)."),
    ("local", "covisibility_stride", "The depth-consistency test of non-centre views runs on every n-th pixel in x and y (1: all; the centre's always runs on all)."),
    ("local", "virtual_points_per_star", "Virtual points kept per star from the centre's depth (paper: about 100); 0: none."),
    ("local", "executor", "Where stars run: local (this process) or ray (Ray tasks on a cluster, one actor per GPU; the Python backend only; results go to the same cache, so a run resumes on either)."),
    ("local", "ray_address", "Ray cluster to use with executor = \"ray\": empty starts a local Ray instance; \"auto\" or \"host:port\" joins a running cluster."),
    ("local", "ray_gpus_per_star", "GPUs per Ray star actor (1: one GPU each; 0 for a CPU-only cluster)."),
    ("local", "ray_workers", "Ray actors and stars in flight (0: as many as the cluster's GPUs allow, at least [run] threads in flight)."),
    ("local", "tracker_options", "Tracker-specific options, passed to the tracker unchanged (synthetic: num_queries, noise_px, dropout, outlier_fraction, occlusion_rel, depth_max_side, seed)."),
    ("local", "options", "Backend-specific options, passed to the plugin unchanged."),
    ("motion_averaging", "", "Intrinsics, rotation and similarity averaging (paper Sec. 3.3)."),
    ("motion_averaging", "rotation_loss", "Robust loss of rotation averaging (paper eq. 8: huber)."),
    ("motion_averaging", "rotation_loss_scale", "Scale of the rotation loss (radians)."),
    ("motion_averaging", "max_rotation_error_deg", "Relative rotations deviating more than this after averaging are dropped."),
    ("motion_averaging", "similarity_loss", "Robust loss of similarity averaging (paper eq. 9)."),
    ("motion_averaging", "similarity_loss_scale", "Scale of the similarity loss."),
    ("motion_averaging", "min_triangulation_angle_deg", "Edges whose median triangulation angle is below this are skipped in similarity averaging."),
    ("motion_averaging", "star_scale_init", "Where similarity averaging's star scales start: unit (every star's median baseline the same length; default) or tree (the paper's maximum spanning tree of measured scale ratios, which drifts along long corridors)."),
    ("motion_averaging", "min_overlap", "Star edges with a smaller overlap are dropped unless the graph needs them to stay connected (the paper's filter; an overlap-0 edge it needs is revived at 0.01). 0: off, every edge keeps its weight (the reference's behaviour)."),
    ("bundle_adjustment", "", "Augmented bundle adjustment (paper Sec. 3.4)."),
    ("bundle_adjustment", "loss", "Robust loss of real (SIFT / deep) observations: a built-in or a loaded plugin's name."),
    ("bundle_adjustment", "loss_scale", "Scale of that loss (pixels)."),
    ("bundle_adjustment", "virtual_loss", "Robust loss of virtual observations."),
    ("bundle_adjustment", "virtual_loss_scale", "Scale a of the virtual loss in pixels (Arctan: rho(s) = a^2 atan(s / a^2); the paper's Ceres ArctanLoss(5) is a = sqrt(5))."),
    ("bundle_adjustment", "virtual_weight", "Weight w of every virtual residual, w rho(s) (Ceres' ScaledLoss). The paper uses 1; 0.01 here: a virtual observation carries its star's relative pose, whose error is shared by the star's ~100 points and larger than a SIFT keypoint's, and at weight 1 the virtual tracks pull views that SIFT places well back towards the stars (bench/hybrid: courtyard AUC@1 76.5 with SIFT + deep tracks, 40.4 adding virtual tracks at weight 1, 78.5 at 0.01). With exact stars (a synthetic check) 1 is better."),
    ("bundle_adjustment", "virtual_min_angle_deg", "Virtual observations whose ray is within this angle of the image plane are skipped."),
    ("bundle_adjustment", "max_iterations", "Levenberg-Marquardt iterations per solve (stock Ceres tolerances stop most solves well before; COLMAP's cap is 100, the paper's 200; the refinement runs several solves, so 50 each)."),
    ("bundle_adjustment", "min_track_length", "Points seen in fewer images stay out of the bundle adjustments and are re-estimated at the adjusted cameras afterwards (GLOMAP's min_num_view_per_track = 3): a two-view track has no third view to expose a wrong match. 0 or 2: every track adjusts the poses."),
    ("bundle_adjustment", "refine_focal_length", "Refine focal lengths."),
    ("bundle_adjustment", "refine_principal_point", "Refine the principal point of every camera."),
    ("bundle_adjustment", "principal_point_min_images", "Estimate the principal point of a camera with at least this many registered images (tested after the refinement: see the next two keys; kept only within 10% of the image size from the centre). 0: never."),
    ("bundle_adjustment", "refine_extra_params", "Refine distortion parameters."),
    ("bundle_adjustment", "principal_point_min_fov_deg", "... and whose field of view (longer side) is at least this wide, in degrees (0: any). Was 40: templeSparseRing (24°) drifted 30 px, but that came from refining at the wrong focal length (768 px, true 1,520), which second_pass_min_focal_change now corrects; at the refined focal length its principal point lands within 5 px of the truth, 17 px off centre (AUC@3 67 -> 91, docs/benchmarks.md)."),
    ("bundle_adjustment", "principal_point_min_gain", "... and only if freeing it lowers the RMS reprojection error by at least this fraction, without raising the RMS over every observation (two-view tracks included); otherwise it stays at the image centre, COLMAP's default."),
    ("bundle_adjustment", "register_missing_images", "After the refinement, register the images no model holds (dropped by the view graph or the averaging) against the model's points (P3P + RANSAC, ≥ 30 inliers and ≥ 25%), then refine again with them."),
    ("bundle_adjustment", "relocalize_images", "After the refinement, re-estimate every registered image's pose by P3P + RANSAC from its matches to the model's points; where that pose has at least 1.25x the image's observations as inliers and turns the camera by at least 1 and at most 45 degrees (a view the refinement left in a wrong basin; a larger turn is taken for a symmetry and left alone), move the image there and refine again (at most 2 passes; report.json lists them under refinement[k].relocalized)."),
    ("bundle_adjustment", "second_pass_min_focal_change", "Classical backend: when the refinement moves the focal length of a camera without known intrinsics by at least this fraction of the value its stars were built with, the run goes once more from the view graph on with the refined value (that camera's pairs re-estimated as calibrated pairs, new stars, averaging, refinement): the stars' relative poses depend on the focal length, and a capture whose pairs do not determine it (a ring, a turntable) is averaged at the wrong one. The second pass is kept unless it registers fewer images; report.json's second_pass says what it did. 0: never."),
    ("bundle_adjustment", "refine_known_intrinsics", "Also refine cameras whose intrinsics are known (features.camera_params; imported priors with run.database_intrinsics = known)."),
    ("tracks", "", "Tracks of the augmented bundle adjustment (paper Sec. 3.4)."),
    ("tracks", "use", "Track kinds: any of sift, deep (from [local] tracker), virtual (from the backend's depth); sift is required. A kind whose source is missing (classical backend: no depth; tracker none: no deep tracks) adds nothing."),
    ("tracks", "deep_snap_radius_px", "Deep-track observations within this distance of a SIFT keypoint are snapped to it (paper: 1 px); the others become new keypoints."),
    ("tracks", "min_sift_support", "Deep and virtual tracks are added only for image pairs with at most this many supporting tracks (paper: 512)."),
    ("tracks", "virtual_global_fraction", "Fraction of each star's virtual points observed through the global poses instead of the star's own (paper: 10%)."),
    ("tracks", "virtual_max_angle_error_deg", "A virtual observation whose ray is farther than this from the ray through the global poses is dropped (reference: 0.5)."),
    ("tracks", "max_virtual_tracks", "At most this many virtual tracks per model (0: no cap)."),
    ("tracks", "virtual_per_pair", "Also mix per pair: a virtual observation in a member is kept only when the member's pair with the star centre has at most min_sift_support SIFT matches (the reference mixes per track only: a track stays when any of its pairs is under-supported)."),
    ("export", "", "Exports of the final models, written at the end of the run to <output>/export/<k>/ (k: the model's index in sparse/)."),
    ("export", "formats", "Any of undistorted (images/ undistorted to PINHOLE cameras + sparse/, COLMAP's image_undistorter: what 3DGS / gsplat read; needs [run] images), nerfstudio (transforms.json + sparse_pc.ply, images linked), ply (points3D.ply). Empty: none."),
    ("export", "max_models", "Export the largest this many models; 0: all."),
    ("plugins", "", "Dynamic plugins."),
    ("plugins", "load", "Plugin libraries (.so) to load; their names can then be used wherever a plugin is chosen."),
];

/// 1-based (line, column) of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rfind('\n').map(|i| offset - i).unwrap_or(offset + 1);
    (line, col)
}

/// Parses a `--set` value as a TOML value; bare words become strings.
fn parse_override_value(raw: &str) -> toml::Value {
    match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

impl PipelineConfig {
    /// The defaults as a TOML table (sections → keys).
    pub fn defaults_table() -> toml::Table {
        toml::Table::try_from(PipelineConfig::default()).expect("the default config serializes")
    }

    /// Parses TOML text. `path` is used in error messages and to resolve relative paths.
    pub fn from_toml_str(text: &str, path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table: toml::Table = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((0, 0));
            ConfigError::Parse { path: path.to_path_buf(), line, column, message: e.message().to_string() }
        })?;
        // Validate the file's keys against the schema first, so an unknown key is reported
        // with its line even when overrides are present.
        Self::deserialize_table(&table, text, path)?;
        if !overrides.is_empty() {
            Self::apply_overrides(&mut table, overrides)?;
        }
        let mut cfg = Self::deserialize_table(&table, text, path)?;
        cfg.base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Ok(cfg)
    }

    fn deserialize_table(table: &toml::Table, text: &str, path: &Path) -> Result<Self, ConfigError> {
        // Re-parse from text for spans when the table is the file itself; otherwise from the table.
        let rendered = toml::to_string(table)
            .map_err(|e| ConfigError::Invalid { path: path.to_path_buf(), message: e.to_string() })?;
        let source =
            if toml::from_str::<toml::Table>(text).ok().as_ref() == Some(table) { text } else { rendered.as_str() };
        toml::from_str::<PipelineConfig>(source).map_err(|e| {
            let (line, column) = e.span().map(|s| line_col(source, s.start)).unwrap_or((0, 0));
            if std::ptr::eq(source, text) {
                ConfigError::Parse { path: path.to_path_buf(), line, column, message: e.message().to_string() }
            } else {
                ConfigError::Invalid {
                    path: path.to_path_buf(),
                    message: format!("after --set overrides: {}", e.message()),
                }
            }
        })
    }

    /// Applies `section.key=value` assignments; the key must exist in the schema
    /// (free-form tables such as `local.options.*` accept any key).
    pub fn apply_overrides(table: &mut toml::Table, overrides: &[String]) -> Result<(), ConfigError> {
        let defaults = Self::defaults_table();
        for assignment in overrides {
            let bad = |message: String| ConfigError::Override { assignment: assignment.clone(), message };
            let (key, raw) = assignment.split_once('=').ok_or_else(|| bad("expected section.key=value".into()))?;
            let parts: Vec<&str> = key.trim().split('.').collect();
            if parts.len() < 2 || parts.iter().any(|p| p.is_empty()) {
                return Err(bad("expected section.key=value".into()));
            }
            let section = parts[0];
            let Some(toml::Value::Table(default_section)) = defaults.get(section) else {
                return Err(bad(format!("unknown section '{section}'")));
            };
            let free_form = matches!(default_section.get(parts[1]), Some(toml::Value::Table(t)) if t.is_empty());
            if !default_section.contains_key(parts[1]) || (parts.len() > 2 && !free_form) {
                return Err(bad(format!("unknown key '{key}'")));
            }
            let mut value = parse_override_value(raw.trim());
            // A string-typed key keeps the raw text (so `--set local.backend=1` is the string "1").
            if let Some(toml::Value::String(_)) = default_section.get(parts[1]) {
                if !matches!(value, toml::Value::String(_)) {
                    value = toml::Value::String(raw.trim().to_string());
                }
            }
            let mut node = &mut *table;
            for p in &parts[..parts.len() - 1] {
                let entry = node.entry(p.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
                node = match entry {
                    toml::Value::Table(t) => t,
                    _ => return Err(bad(format!("'{p}' is not a table"))),
                };
            }
            node.insert(parts[parts.len() - 1].to_string(), value);
        }
        Ok(())
    }

    /// Reads and parses a config file, then applies the overrides.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        Self::from_toml_str(&text, path, overrides)
    }

    /// The defaults with overrides applied (no file).
    pub fn defaults_with(overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table = Self::defaults_table();
        Self::apply_overrides(&mut table, overrides)?;
        let text = toml::to_string(&table)
            .map_err(|e| ConfigError::Invalid { path: "<defaults>".into(), message: e.to_string() })?;
        Self::from_toml_str(&text, Path::new("<defaults>"), &[])
    }

    /// `path` resolved against the config file's directory (unchanged if absolute or empty).
    pub fn resolve(&self, path: &Path) -> PathBuf {
        if path.as_os_str().is_empty() || path.is_absolute() {
            path.to_path_buf()
        } else {
            self.base_dir.join(path)
        }
    }

    /// A complete, commented config file with every default.
    pub fn print_defaults() -> String {
        let defaults = Self::defaults_table();
        let mut out = String::from(
            "# gluemap pipeline configuration — every key with its default.\n# Run: gluemap --config pipeline.toml [--set section.key=value ...]\n",
        );
        let mut current = "";
        for (section, key, doc) in KEY_DOCS {
            if key.is_empty() {
                out.push_str(&format!("\n# {doc}\n[{section}]\n"));
                current = section;
                continue;
            }
            debug_assert_eq!(*section, current);
            let value = defaults.get(*section).and_then(|s| s.get(*key));
            out.push_str(&format!("# {doc}\n"));
            match value {
                Some(toml::Value::Table(t)) if t.is_empty() => out.push_str(&format!("{key} = {{}}\n")),
                Some(v) => out.push_str(&format!("{key} = {}\n", render_value(v))),
                None => out.push_str(&format!("# {key} = (no default)\n")),
            }
        }
        out
    }
}

fn render_value(v: &toml::Value) -> String {
    match v {
        toml::Value::Float(f) if f.fract() == 0.0 && f.is_finite() => format!("{f:.1}"),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_is_documented_and_every_doc_is_a_key() {
        let defaults = PipelineConfig::defaults_table();
        for (section, value) in &defaults {
            let toml::Value::Table(keys) = value else { panic!("{section} is not a table") };
            assert!(KEY_DOCS.iter().any(|(s, k, _)| s == section && k.is_empty()), "section {section} undocumented");
            for key in keys.keys() {
                assert!(KEY_DOCS.iter().any(|(s, k, _)| s == section && k == key), "{section}.{key} undocumented");
            }
        }
        for (section, key, _) in KEY_DOCS {
            if !key.is_empty() {
                assert!(
                    defaults.get(*section).and_then(|s| s.get(*key)).is_some(),
                    "doc for missing key {section}.{key}"
                );
            }
        }
    }

    #[test]
    fn printed_defaults_parse_back_to_the_defaults() {
        let text = PipelineConfig::print_defaults();
        let cfg = PipelineConfig::from_toml_str(&text, Path::new("defaults.toml"), &[]).unwrap();
        assert_eq!(PipelineConfig { base_dir: PathBuf::new(), ..cfg }, PipelineConfig::default());
    }

    #[test]
    fn unknown_key_names_key_file_and_line() {
        let text = "[run]\nseed = 3\n\n[bundle_adjustment]\nloss = \"cauchy\"\nlos_scale = 2.0\n";
        let err = PipelineConfig::from_toml_str(text, Path::new("/x/pipeline.toml"), &[]).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("/x/pipeline.toml:6:"), "{msg}");
        assert!(msg.contains("los_scale"), "{msg}");
        let err = PipelineConfig::from_toml_str("[nonsense]\na = 1\n", Path::new("p.toml"), &[]).unwrap_err();
        assert!(err.to_string().contains("p.toml:1:") && err.to_string().contains("nonsense"), "{err}");
    }

    #[test]
    fn malformed_toml_and_wrong_types_are_located() {
        let err = PipelineConfig::from_toml_str("[run]\nseed = \n", Path::new("p.toml"), &[]).unwrap_err();
        assert!(err.to_string().starts_with("p.toml:2:"), "{err}");
        let err = PipelineConfig::from_toml_str("[run]\nseed = \"three\"\n", Path::new("p.toml"), &[]).unwrap_err();
        assert!(err.to_string().starts_with("p.toml:2:"), "{err}");
    }

    #[test]
    fn overrides_apply_and_are_checked() {
        let text = "[local]\nbackend = \"classical\"\n";
        let cfg = PipelineConfig::from_toml_str(
            text,
            Path::new("/cfg/p.toml"),
            &[
                "local.backend=vggt".into(),
                "run.seed=42".into(),
                "bundle_adjustment.loss_scale=2.5".into(),
                "local.options.patch=14".into(),
            ],
        )
        .unwrap();
        assert_eq!(cfg.local.backend, "vggt");
        assert_eq!(cfg.run.seed, 42);
        assert_eq!(cfg.bundle_adjustment.loss_scale, 2.5);
        assert_eq!(cfg.local.options.get("patch"), Some(&toml::Value::Integer(14)));
        assert_eq!(cfg.resolve(Path::new("imgs")), PathBuf::from("/cfg/imgs"));
        for bad in ["local.backnd=x", "nosection.key=1", "run=3", "run.seed", "run.seed.x=1"] {
            let err = PipelineConfig::from_toml_str(text, Path::new("p.toml"), &[bad.to_string()]).unwrap_err();
            assert!(matches!(err, ConfigError::Override { .. }), "{bad}: {err}");
        }
        let err = PipelineConfig::from_toml_str(text, Path::new("p.toml"), &["run.seed=minus".into()]).unwrap_err();
        assert!(err.to_string().contains("--set"), "{err}");
    }
}
