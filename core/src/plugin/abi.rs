//! The C ABI between gluemap and dynamic (`.so`) plugins — version 5.
//!
//! A plugin is a `cdylib` exporting one symbol, [`ENTRY_SYMBOL`] (`gluemap_plugin_entry`),
//! an `extern "C" fn() -> *const PluginDescriptor`. The descriptor says which ABI version it was
//! built for, its size (so later versions may append fields), its kind, its name, and
//! `create`/`destroy` functions for its state; `vtable` points at the kind-specific table
//! (v5 defines one per slot: [`LossVTable`] for robust losses, [`FeatureExtractorVTable`] for
//! feature extractors, [`RetrieverVTable`] for retrievers, [`PairScorerVTable`] for pair
//! scorers, [`LocalReconstructorVTable`] for local (star) reconstructors and [`TrackerVTable`]
//! for deep-track trackers; v5 added the feature extractor and the tracker, v4 the image names
//! of [`PairEvidenceView`], v3 the local reconstructor, v2 the retriever and pair scorer, v1 had
//! the loss only). Rules:
//!
//! * Everything crossing the boundary is `#[repr(C)]`; strings are NUL-terminated UTF-8;
//!   the plugin's configuration crosses as a TOML string.
//! * Errors are returned as a non-zero status (or a null state from `create`) with a message
//!   written into the host's [`ErrorBuffer`].
//! * **No panic may unwind across the boundary**: every entry point catches panics and turns
//!   them into an error. Plugins written in Rust get this for free from
//!   [`export_loss_plugin!`](crate::export_loss_plugin),
//!   [`export_feature_extractor_plugin!`](crate::export_feature_extractor_plugin),
//!   [`export_retriever_plugin!`](crate::export_retriever_plugin),
//!   [`export_pair_scorer_plugin!`](crate::export_pair_scorer_plugin),
//!   [`export_local_reconstructor_plugin!`](crate::export_local_reconstructor_plugin) and
//!   [`export_tracker_plugin!`](crate::export_tracker_plugin).
//! * Inputs are host-owned views valid for the call only. Outputs: a pair scorer writes into a
//!   host-allocated array; a retriever returns a plugin-allocated [`PairList`] that the host
//!   hands back to the plugin's `free_pairs`, a feature extractor a [`FeatureOutput`] handed
//!   back to `free_features`, a local reconstructor a [`StarOutput`] handed back to its
//!   `free_star`, a tracker a [`TrackList`] handed back to `free_tracks` (memory is freed by
//!   whoever allocated it).
//! * The plugin owns and frees its state (`destroy`); the host never unloads a library.
//!
//! The full contract, with a C header equivalent, is in `docs/plugins.md`.

use std::ffi::{c_char, c_void, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};

/// The ABI version this host speaks. Bumped on any incompatible change.
pub const ABI_VERSION: u32 = 5;

/// The one symbol every plugin exports (NUL-terminated for `dlsym`).
pub const ENTRY_SYMBOL: &[u8] = b"gluemap_plugin_entry\0";

/// Plugin kinds: one per pipeline slot, each with its vtable (v5 defines all six).
pub mod kind {
    pub const ROBUST_LOSS: u32 = 1;
    pub const FEATURE_EXTRACTOR: u32 = 2;
    pub const RETRIEVER: u32 = 3;
    pub const PAIR_SCORER: u32 = 4;
    pub const LOCAL_RECONSTRUCTOR: u32 = 5;
    pub const TRACKER: u32 = 6;
}

/// Status codes returned by plugin entry points.
pub mod status {
    pub const OK: i32 = 0;
    pub const ERROR: i32 = 1;
    pub const PANIC: i32 = 2;
}

/// A host-owned buffer the plugin writes an error message into (NUL-terminated, truncated
/// to `capacity − 1` bytes).
#[repr(C)]
pub struct ErrorBuffer {
    pub data: *mut c_char,
    pub capacity: usize,
}

impl ErrorBuffer {
    /// Writes `msg` (truncated) into the buffer. Safe to call with a null buffer.
    ///
    /// # Safety
    /// `buf` is null or points to a valid `ErrorBuffer` whose `data` has `capacity` bytes.
    pub unsafe fn write(buf: *mut ErrorBuffer, msg: &str) {
        let Some(buf) = (unsafe { buf.as_mut() }) else { return };
        if buf.data.is_null() || buf.capacity == 0 {
            return;
        }
        let bytes = msg.as_bytes();
        let n = bytes.len().min(buf.capacity - 1);
        unsafe {
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), buf.data as *mut u8, n);
            *buf.data.add(n) = 0;
        }
    }
}

/// What `gluemap_plugin_entry` returns.
#[repr(C)]
pub struct PluginDescriptor {
    /// Must equal the host's [`ABI_VERSION`].
    pub abi_version: u32,
    /// `size_of::<PluginDescriptor>()` as the plugin saw it.
    pub struct_size: u32,
    /// One of [`kind`].
    pub kind: u32,
    /// The plugin's name, by which configs select it (NUL-terminated, static).
    pub name: *const c_char,
    /// One line of description (NUL-terminated, static).
    pub description: *const c_char,
    /// Creates the plugin state from a TOML string (its config table); null on error.
    pub create: unsafe extern "C" fn(config_toml: *const c_char, error: *mut ErrorBuffer) -> *mut c_void,
    /// Frees a state returned by `create`.
    pub destroy: unsafe extern "C" fn(state: *mut c_void),
    /// The kind-specific function table.
    pub vtable: *const c_void,
}

// The descriptor is immutable static data.
unsafe impl Sync for PluginDescriptor {}

/// Function table of a robust-loss plugin (Ceres semantics, see [`crate::optim::loss`]).
#[repr(C)]
pub struct LossVTable {
    pub struct_size: u32,
    /// Writes `[ρ(s), ρ'(s), ρ''(s)]` to `out` (3 doubles). Must be thread-safe for one state.
    pub evaluate: unsafe extern "C" fn(state: *const c_void, s: f64, out: *mut f64, error: *mut ErrorBuffer) -> i32,
}

unsafe impl Sync for LossVTable {}

/// One image as a retriever sees it (host-owned, valid during the call). Keypoints are
/// `num_keypoints × 4` floats `x, y, scale, orientation` (pixels, COLMAP's convention: the
/// centre of the top-left pixel is (0.5, 0.5); radians); descriptors `num_keypoints ×
/// descriptor_dim` bytes, row-major.
#[repr(C)]
pub struct RetrievalImageView {
    pub image_id: u32,
    pub name: *const c_char,
    pub num_keypoints: usize,
    pub keypoints: *const f32,
    pub descriptor_dim: usize,
    pub descriptors: *const u8,
}

/// An image pair by ids.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImagePairView {
    pub image_id1: u32,
    pub image_id2: u32,
}

/// Pairs returned by a retriever: allocated by the plugin, freed by its `free_pairs`.
#[repr(C)]
pub struct PairList {
    pub pairs: *mut ImagePairView,
    pub len: usize,
}

/// Function table of a retriever plugin (kind 3).
#[repr(C)]
pub struct RetrieverVTable {
    pub struct_size: u32,
    /// Candidate pairs among `images` (`num_images` views) into `out`.
    pub candidate_pairs: unsafe extern "C" fn(
        state: *const c_void,
        images: *const RetrievalImageView,
        num_images: usize,
        out: *mut PairList,
        error: *mut ErrorBuffer,
    ) -> i32,
    /// Frees a list filled by `candidate_pairs`.
    pub free_pairs: unsafe extern "C" fn(state: *const c_void, list: *mut PairList),
}

unsafe impl Sync for RetrieverVTable {}

/// A verified pair as a pair scorer sees it. `has_pose = 1` when `cam2_from_cam1` is known:
/// rotation as a unit quaternion `w, x, y, z`, translation `x, y, z`. `name1` / `name2`: the
/// images' names relative to the image folder (NUL-terminated UTF-8, host-owned, valid for the
/// call; null or empty when unknown), so that a learned scorer can read the pixels (v4).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairEvidenceView {
    pub image_id1: u32,
    pub image_id2: u32,
    pub num_matches: u64,
    pub num_inliers: u64,
    pub has_pose: u32,
    pub rotation_wxyz: [f64; 4],
    pub translation: [f64; 3],
    pub name1: *const c_char,
    pub name2: *const c_char,
}

impl PairEvidenceView {
    /// The two names (empty when null or not UTF-8). Valid only during the `score` call that
    /// received the view.
    pub fn names(&self) -> (&str, &str) {
        let read =
            |p: *const c_char| if p.is_null() { "" } else { unsafe { CStr::from_ptr(p) }.to_str().unwrap_or("") };
        (read(self.name1), read(self.name2))
    }
}

/// Function table of a pair-scorer plugin (kind 4).
#[repr(C)]
pub struct PairScorerVTable {
    pub struct_size: u32,
    /// Writes one score in `[0, 1]` per evidence into `scores` (host-allocated, `num` doubles).
    pub score: unsafe extern "C" fn(
        state: *const c_void,
        evidence: *const PairEvidenceView,
        num: usize,
        scores: *mut f64,
        error: *mut ErrorBuffer,
    ) -> i32,
}

unsafe impl Sync for PairScorerVTable {}

/// One image of a star as a local reconstructor sees it (host-owned, valid during the call).
/// `path` is the image file (empty when the run has no image folder, e.g. a database import);
/// `prior_focal_length` is the camera's focal length in pixels when it is known (EXIF or the
/// user), else 0.
#[repr(C)]
pub struct StarImageView {
    pub image_id: u32,
    pub camera_id: u32,
    pub name: *const c_char,
    pub path: *const c_char,
    pub width: u32,
    pub height: u32,
    pub prior_focal_length: f64,
}

/// One member of a star's reconstruction, written by the plugin. `cam_from_star` is the
/// member's pose in the centre camera's frame (unit quaternion `w, x, y, z`, translation; one
/// unknown scale per star); `focal_length` in pixels of the original image; `overlap` with the
/// centre in `[0, 1]`; `triangulation_angle_deg` NaN when unknown. Depth: `depth_width ×
/// depth_height` row-major floats (0 = unknown) with as many confidences, both plugin-owned
/// until `free_star`; `depth_width = 0` means no depth.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct StarMemberView {
    pub image_id: u32,
    pub rotation_wxyz: [f64; 4],
    pub translation: [f64; 3],
    pub focal_length: f64,
    pub overlap: f64,
    pub triangulation_angle_deg: f64,
    pub depth_width: u32,
    pub depth_height: u32,
    pub depth: *const f32,
    pub confidence: *const f32,
}

/// A star's reconstruction returned by a local reconstructor: `len` members (the centre
/// first), allocated by the plugin together with everything they point to (`owner` is the
/// plugin's handle on that memory) and freed by its `free_star`.
#[repr(C)]
pub struct StarOutput {
    pub members: *const StarMemberView,
    pub len: usize,
    pub owner: *mut c_void,
}

/// Function table of a local-reconstructor plugin (kind 5: the feedforward backend slot).
#[repr(C)]
pub struct LocalReconstructorVTable {
    pub struct_size: u32,
    /// Reconstructs the star whose images are `images` (`num_images` views, the centre first)
    /// into `out`. May be called from several threads at once with one state.
    pub reconstruct: unsafe extern "C" fn(
        state: *const c_void,
        images: *const StarImageView,
        num_images: usize,
        out: *mut StarOutput,
        error: *mut ErrorBuffer,
    ) -> i32,
    /// Frees an output filled by `reconstruct`.
    pub free_star: unsafe extern "C" fn(state: *const c_void, out: *mut StarOutput),
}

unsafe impl Sync for LocalReconstructorVTable {}

/// One image as a feature extractor sees it (host-owned, valid during the call): the decoded
/// grey image the built-in SIFT gets (`width × height` row-major floats in `[0, 1]`, COLMAP: the
/// 8-bit grey value / 255, full resolution) plus the image's `name` in the run and its file
/// `path` (empty when unknown), for extractors that read the file themselves (e.g. in colour).
#[repr(C)]
pub struct FeatureImageView {
    pub name: *const c_char,
    pub path: *const c_char,
    pub width: u32,
    pub height: u32,
    pub pixels: *const f32,
}

/// Features returned by a feature extractor, allocated by the plugin (`owner` is its handle on
/// the memory) and freed by its `free_features`: `num_keypoints × 4` floats `x, y, scale,
/// orientation` (COLMAP pixels: the centre of the top-left pixel is (0.5, 0.5); radians) and
/// `num_keypoints × descriptor_dim` descriptor bytes, row-major (the matcher compares them as
/// SIFT's: L2 on the bytes, ratio test).
#[repr(C)]
pub struct FeatureOutput {
    pub keypoints: *const f32,
    pub num_keypoints: usize,
    pub descriptor_dim: usize,
    pub descriptors: *const u8,
    pub owner: *mut c_void,
}

/// Function table of a feature-extractor plugin (kind 2).
#[repr(C)]
pub struct FeatureExtractorVTable {
    pub struct_size: u32,
    /// Features of `image` into `out`. May be called from several threads at once with one state.
    pub extract: unsafe extern "C" fn(
        state: *const c_void,
        image: *const FeatureImageView,
        out: *mut FeatureOutput,
        error: *mut ErrorBuffer,
    ) -> i32,
    /// Frees an output filled by `extract`.
    pub free_features: unsafe extern "C" fn(state: *const c_void, out: *mut FeatureOutput),
}

unsafe impl Sync for FeatureExtractorVTable {}

/// One observation of a deep track: a point of image `image_id` in COLMAP pixels.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackObservationView {
    pub image_id: u32,
    pub x: f64,
    pub y: f64,
}

/// Tracks returned by a tracker, allocated by the plugin (`owner`) and freed by its
/// `free_tracks`: track `t` is `observations[track_offsets[t] .. track_offsets[t + 1]]`
/// (`track_offsets` has `num_tracks + 1` entries, the first 0, the last `num_observations`).
#[repr(C)]
pub struct TrackList {
    pub observations: *const TrackObservationView,
    pub num_observations: usize,
    pub track_offsets: *const usize,
    pub num_tracks: usize,
    pub owner: *mut c_void,
}

/// Function table of a tracker plugin (kind 6: deep tracks, VGGSfM in the paper §3.4).
#[repr(C)]
pub struct TrackerVTable {
    pub struct_size: u32,
    /// Tracks across the star whose images are `images` (`num_images` views, the centre first)
    /// into `out`. `queries` are `num_queries × 2` doubles: candidate query points in the centre
    /// image (its SIFT keypoints, COLMAP pixels; the tracker may subsample them or detect its
    /// own). May be called from several threads at once with one state.
    pub track: unsafe extern "C" fn(
        state: *const c_void,
        images: *const StarImageView,
        num_images: usize,
        queries: *const f64,
        num_queries: usize,
        out: *mut TrackList,
        error: *mut ErrorBuffer,
    ) -> i32,
    /// Frees a list filled by `track`.
    pub free_tracks: unsafe extern "C" fn(state: *const c_void, out: *mut TrackList),
}

unsafe impl Sync for TrackerVTable {}

/// The state of a Rust plugin of any kind: built from its config table.
pub trait PluginState: Send + Sync + Sized + 'static {
    /// Builds the plugin from its config table (e.g. `{ scale = 2.0 }`).
    fn create(config: &toml::Table) -> Result<Self, String>;
}

/// What a Rust robust-loss plugin implements; [`export_loss_plugin!`](crate::export_loss_plugin)
/// generates the C ABI around it.
pub trait LossPlugin: PluginState {
    /// `[ρ(s), ρ'(s), ρ''(s)]`.
    fn evaluate(&self, s: f64) -> Result<[f64; 3], String>;
}

/// One image of [`RetrieverPlugin::candidate_pairs`]: the safe view of a [`RetrievalImageView`].
#[derive(Debug, Clone, Copy)]
pub struct RetrievalImage<'a> {
    pub image_id: u32,
    pub name: &'a str,
    /// `x, y, scale, orientation` per keypoint.
    pub keypoints: &'a [[f32; 4]],
    pub descriptor_dim: usize,
    pub descriptors: &'a [u8],
}

/// What a Rust retriever plugin implements ([`export_retriever_plugin!`](crate::export_retriever_plugin)).
pub trait RetrieverPlugin: PluginState {
    /// Candidate pairs `(id1, id2)` among the images.
    fn candidate_pairs(&self, images: &[RetrievalImage<'_>]) -> Result<Vec<(u32, u32)>, String>;
}

/// What a Rust pair-scorer plugin implements ([`export_pair_scorer_plugin!`](crate::export_pair_scorer_plugin)).
pub trait PairScorerPlugin: PluginState {
    /// One score in `[0, 1]` per evidence.
    fn score(&self, evidence: &[PairEvidenceView]) -> Result<Vec<f64>, String>;
}

/// One image of [`LocalReconstructorPlugin::reconstruct`]: the safe view of a [`StarImageView`].
#[derive(Debug, Clone, Copy)]
pub struct StarImage<'a> {
    pub image_id: u32,
    pub camera_id: u32,
    pub name: &'a str,
    pub path: &'a str,
    pub width: u32,
    pub height: u32,
    pub prior_focal_length: Option<f64>,
}

/// A member's depth, owned by the plugin until the host has copied it: any storage that
/// derefs to `f32`s (a `Vec`, or a handle on an array another runtime owns, which is what makes
/// zero-copy outputs possible).
pub struct MemberDepth {
    pub width: u32,
    pub height: u32,
    pub depth: Box<dyn AsRef<[f32]> + Send>,
    pub confidence: Box<dyn AsRef<[f32]> + Send>,
}

/// One member of a star reconstruction returned by a [`LocalReconstructorPlugin`].
pub struct StarMemberOutput {
    pub image_id: u32,
    pub rotation_wxyz: [f64; 4],
    pub translation: [f64; 3],
    pub focal_length: f64,
    pub overlap: f64,
    pub triangulation_angle_deg: Option<f64>,
    pub depth: Option<MemberDepth>,
}

/// What a Rust local-reconstructor plugin implements
/// ([`export_local_reconstructor_plugin!`](crate::export_local_reconstructor_plugin)).
pub trait LocalReconstructorPlugin: PluginState {
    /// The members of the star whose images are `images` (the centre first).
    fn reconstruct(&self, images: &[StarImage<'_>]) -> Result<Vec<StarMemberOutput>, String>;
}

/// The image of [`FeatureExtractorPlugin::extract`]: the safe view of a [`FeatureImageView`].
#[derive(Debug, Clone, Copy)]
pub struct FeatureImage<'a> {
    pub name: &'a str,
    pub path: &'a str,
    pub width: u32,
    pub height: u32,
    /// `width × height` grey values in `[0, 1]`, row-major.
    pub pixels: &'a [f32],
}

/// What a Rust feature-extractor plugin implements
/// ([`export_feature_extractor_plugin!`](crate::export_feature_extractor_plugin)).
pub trait FeatureExtractorPlugin: PluginState {
    fn extract(&self, image: &FeatureImage<'_>) -> Result<crate::pipeline::stages::Features, String>;
}

/// What a Rust tracker plugin implements ([`export_tracker_plugin!`](crate::export_tracker_plugin)).
pub trait TrackerPlugin: PluginState {
    /// Tracks across the star `images` (the centre first) from candidate `queries` in the centre
    /// image (COLMAP pixels); each track is `(image_id, [x, y])` observations.
    fn track(&self, images: &[StarImage<'_>], queries: &[[f64; 2]]) -> Result<Vec<Vec<(u32, [f64; 2])>>, String>;
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic payload".to_string()
    }
}

/// `create` for any [`PluginState`]; used by the export macros.
///
/// # Safety
/// `config_toml` is null or a valid NUL-terminated string; `error` as in [`ErrorBuffer::write`].
pub unsafe extern "C" fn plugin_create<T: PluginState>(
    config_toml: *const c_char,
    error: *mut ErrorBuffer,
) -> *mut c_void {
    let result = catch_unwind(AssertUnwindSafe(|| {
        let text = if config_toml.is_null() {
            ""
        } else {
            unsafe { CStr::from_ptr(config_toml) }.to_str().map_err(|e| format!("config is not UTF-8: {e}"))?
        };
        let table: toml::Table = toml::from_str(text).map_err(|e| format!("config is not valid TOML: {e}"))?;
        T::create(&table)
    }));
    match result {
        Ok(Ok(state)) => Box::into_raw(Box::new(state)) as *mut c_void,
        Ok(Err(msg)) => {
            unsafe { ErrorBuffer::write(error, &msg) };
            std::ptr::null_mut()
        }
        Err(payload) => {
            unsafe { ErrorBuffer::write(error, &format!("plugin panicked in create: {}", panic_message(&*payload))) };
            std::ptr::null_mut()
        }
    }
}

/// `destroy` for any [`PluginState`].
///
/// # Safety
/// `state` is null or was returned by [`plugin_create::<T>`] and not yet destroyed.
pub unsafe extern "C" fn plugin_destroy<T: PluginState>(state: *mut c_void) {
    if !state.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(unsafe { Box::from_raw(state as *mut T) })));
    }
}

/// `evaluate` for a [`LossPlugin`].
///
/// # Safety
/// `state` was returned by [`plugin_create::<T>`]; `out` points to 3 writable doubles.
pub unsafe extern "C" fn loss_evaluate<T: LossPlugin>(
    state: *const c_void,
    s: f64,
    out: *mut f64,
    error: *mut ErrorBuffer,
) -> i32 {
    if state.is_null() || out.is_null() {
        unsafe { ErrorBuffer::write(error, "null state or output pointer") };
        return status::ERROR;
    }
    let plugin = unsafe { &*(state as *const T) };
    guarded(error, || {
        let v = plugin.evaluate(s)?;
        unsafe { std::ptr::copy_nonoverlapping(v.as_ptr(), out, 3) };
        Ok(())
    })
}

/// Runs `f`, turning an error into [`status::ERROR`] and a panic into [`status::PANIC`], with the
/// message in `error`.
fn guarded(error: *mut ErrorBuffer, f: impl FnOnce() -> Result<(), String>) -> i32 {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => status::OK,
        Ok(Err(msg)) => {
            unsafe { ErrorBuffer::write(error, &msg) };
            status::ERROR
        }
        Err(payload) => {
            unsafe { ErrorBuffer::write(error, &format!("plugin panicked: {}", panic_message(&*payload))) };
            status::PANIC
        }
    }
}

/// `candidate_pairs` for a [`RetrieverPlugin`].
///
/// # Safety
/// `state` was returned by [`plugin_create::<T>`]; `images` points to `num_images` valid views
/// (each `name` NUL-terminated, arrays of the stated lengths); `out` is writable.
pub unsafe extern "C" fn retriever_candidate_pairs<T: RetrieverPlugin>(
    state: *const c_void,
    images: *const RetrievalImageView,
    num_images: usize,
    out: *mut PairList,
    error: *mut ErrorBuffer,
) -> i32 {
    if state.is_null() || out.is_null() || (images.is_null() && num_images > 0) {
        unsafe { ErrorBuffer::write(error, "null state, images or output pointer") };
        return status::ERROR;
    }
    let plugin = unsafe { &*(state as *const T) };
    guarded(error, || {
        let views: &[RetrievalImageView] =
            if num_images == 0 { &[] } else { unsafe { std::slice::from_raw_parts(images, num_images) } };
        let mut inputs = Vec::with_capacity(views.len());
        for v in views {
            let name = if v.name.is_null() {
                ""
            } else {
                unsafe { CStr::from_ptr(v.name) }
                    .to_str()
                    .map_err(|_| format!("image {}: name is not UTF-8", v.image_id))?
            };
            let keypoints: &[[f32; 4]] = if v.num_keypoints == 0 || v.keypoints.is_null() {
                &[]
            } else {
                unsafe { std::slice::from_raw_parts(v.keypoints as *const [f32; 4], v.num_keypoints) }
            };
            let nd = v.num_keypoints * v.descriptor_dim;
            let descriptors: &[u8] = if nd == 0 || v.descriptors.is_null() {
                &[]
            } else {
                unsafe { std::slice::from_raw_parts(v.descriptors, nd) }
            };
            inputs.push(RetrievalImage {
                image_id: v.image_id,
                name,
                keypoints,
                descriptor_dim: v.descriptor_dim,
                descriptors,
            });
        }
        let pairs: Vec<ImagePairView> = plugin
            .candidate_pairs(&inputs)?
            .into_iter()
            .map(|(a, b)| ImagePairView { image_id1: a, image_id2: b })
            .collect();
        let mut boxed = pairs.into_boxed_slice();
        let list = PairList { pairs: boxed.as_mut_ptr(), len: boxed.len() };
        std::mem::forget(boxed);
        unsafe { out.write(list) };
        Ok(())
    })
}

/// `free_pairs` for a [`RetrieverPlugin`]: frees what [`retriever_candidate_pairs`] allocated.
///
/// # Safety
/// `list` is null or was filled by [`retriever_candidate_pairs::<T>`] and not yet freed.
pub unsafe extern "C" fn retriever_free_pairs<T: RetrieverPlugin>(_state: *const c_void, list: *mut PairList) {
    let Some(list) = (unsafe { list.as_mut() }) else { return };
    if !list.pairs.is_null() {
        let slice = std::ptr::slice_from_raw_parts_mut(list.pairs, list.len);
        let _ = catch_unwind(AssertUnwindSafe(|| drop(unsafe { Box::from_raw(slice) })));
    }
    list.pairs = std::ptr::null_mut();
    list.len = 0;
}

/// `score` for a [`PairScorerPlugin`].
///
/// # Safety
/// `state` was returned by [`plugin_create::<T>`]; `evidence` points to `num` views and
/// `scores` to `num` writable doubles.
pub unsafe extern "C" fn pair_scorer_score<T: PairScorerPlugin>(
    state: *const c_void,
    evidence: *const PairEvidenceView,
    num: usize,
    scores: *mut f64,
    error: *mut ErrorBuffer,
) -> i32 {
    if state.is_null() || (num > 0 && (evidence.is_null() || scores.is_null())) {
        unsafe { ErrorBuffer::write(error, "null state, evidence or output pointer") };
        return status::ERROR;
    }
    let plugin = unsafe { &*(state as *const T) };
    guarded(error, || {
        let views: &[PairEvidenceView] =
            if num == 0 { &[] } else { unsafe { std::slice::from_raw_parts(evidence, num) } };
        let out = plugin.score(views)?;
        if out.len() != num {
            return Err(format!("{} scores for {num} pairs", out.len()));
        }
        unsafe { std::ptr::copy_nonoverlapping(out.as_ptr(), scores, num) };
        Ok(())
    })
}

/// A host string (null = empty) as UTF-8.
///
/// # Safety
/// `p` is null or a NUL-terminated string valid for `'a`.
unsafe fn host_str<'a>(p: *const c_char, what: impl FnOnce() -> String) -> Result<&'a str, String> {
    if p.is_null() {
        return Ok("");
    }
    unsafe { CStr::from_ptr(p) }.to_str().map_err(|_| format!("{} is not UTF-8", what()))
}

/// The safe views of `num` [`StarImageView`]s (local reconstructor and tracker).
///
/// # Safety
/// `images` points to `num` valid views whose strings are NUL-terminated (or null).
unsafe fn star_images<'a>(images: *const StarImageView, num: usize) -> Result<Vec<StarImage<'a>>, String> {
    let views: &[StarImageView] = if num == 0 { &[] } else { unsafe { std::slice::from_raw_parts(images, num) } };
    views
        .iter()
        .map(|v| {
            Ok(StarImage {
                image_id: v.image_id,
                camera_id: v.camera_id,
                name: unsafe { host_str(v.name, || format!("image {}: name", v.image_id)) }?,
                path: unsafe { host_str(v.path, || format!("image {}: path", v.image_id)) }?,
                width: v.width,
                height: v.height,
                prior_focal_length: (v.prior_focal_length > 0.0).then_some(v.prior_focal_length),
            })
        })
        .collect()
}

/// Frees an output's `owner` (a `Box<O>` made by this module; null is a no-op), never unwinding.
///
/// # Safety
/// `owner` is null or came from `Box::<O>::into_raw` and was not freed yet.
unsafe fn drop_owner<O>(owner: *mut c_void) {
    if !owner.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(unsafe { Box::from_raw(owner as *mut O) })));
    }
}

/// What a [`StarOutput`]'s `owner` holds: the views and the storage they point into.
struct StarOutputOwner {
    views: Vec<StarMemberView>,
    _members: Vec<StarMemberOutput>,
}

/// `reconstruct` for a [`LocalReconstructorPlugin`].
///
/// # Safety
/// `state` was returned by [`plugin_create::<T>`]; `images` points to `num_images` valid views
/// (strings NUL-terminated); `out` is writable.
pub unsafe extern "C" fn local_reconstructor_reconstruct<T: LocalReconstructorPlugin>(
    state: *const c_void,
    images: *const StarImageView,
    num_images: usize,
    out: *mut StarOutput,
    error: *mut ErrorBuffer,
) -> i32 {
    if state.is_null() || out.is_null() || (images.is_null() && num_images > 0) {
        unsafe { ErrorBuffer::write(error, "null state, images or output pointer") };
        return status::ERROR;
    }
    let plugin = unsafe { &*(state as *const T) };
    guarded(error, || {
        let inputs = unsafe { star_images(images, num_images) }?;
        let members = plugin.reconstruct(&inputs)?;
        let mut views = Vec::with_capacity(members.len());
        for m in &members {
            let (dw, dh, depth, confidence) = match &m.depth {
                Some(d) => {
                    let (z, c) = ((*d.depth).as_ref(), (*d.confidence).as_ref());
                    let n = d.width as usize * d.height as usize;
                    if z.len() != n || c.len() != n {
                        return Err(format!(
                            "image {}: depth {}×{} needs {n} values, got {} depths and {} confidences",
                            m.image_id,
                            d.width,
                            d.height,
                            z.len(),
                            c.len()
                        ));
                    }
                    (d.width, d.height, z.as_ptr(), c.as_ptr())
                }
                None => (0, 0, std::ptr::null(), std::ptr::null()),
            };
            views.push(StarMemberView {
                image_id: m.image_id,
                rotation_wxyz: m.rotation_wxyz,
                translation: m.translation,
                focal_length: m.focal_length,
                overlap: m.overlap,
                triangulation_angle_deg: m.triangulation_angle_deg.unwrap_or(f64::NAN),
                depth_width: dw,
                depth_height: dh,
                depth,
                confidence,
            });
        }
        let owner = Box::new(StarOutputOwner { views, _members: members });
        let list = StarOutput {
            members: owner.views.as_ptr(),
            len: owner.views.len(),
            owner: Box::into_raw(owner) as *mut c_void,
        };
        unsafe { out.write(list) };
        Ok(())
    })
}

/// `free_star` for a [`LocalReconstructorPlugin`]: frees what
/// [`local_reconstructor_reconstruct`] allocated.
///
/// # Safety
/// `out` is null or was filled by [`local_reconstructor_reconstruct::<T>`] and not yet freed.
pub unsafe extern "C" fn local_reconstructor_free_star<T: LocalReconstructorPlugin>(
    _state: *const c_void,
    out: *mut StarOutput,
) {
    let Some(out) = (unsafe { out.as_mut() }) else { return };
    unsafe { drop_owner::<StarOutputOwner>(out.owner) };
    out.members = std::ptr::null();
    out.len = 0;
    out.owner = std::ptr::null_mut();
}

/// What a [`FeatureOutput`]'s `owner` holds.
struct FeatureOutputOwner {
    keypoints: Vec<[f32; 4]>,
    descriptors: Vec<u8>,
}

/// `extract` for a [`FeatureExtractorPlugin`]; checks that the descriptors fill
/// `keypoints × descriptor_dim` bytes.
///
/// # Safety
/// `state` was returned by [`plugin_create::<T>`]; `image` points to a valid view whose
/// `pixels` hold `width × height` floats; `out` is writable.
pub unsafe extern "C" fn feature_extractor_extract<T: FeatureExtractorPlugin>(
    state: *const c_void,
    image: *const FeatureImageView,
    out: *mut FeatureOutput,
    error: *mut ErrorBuffer,
) -> i32 {
    let (Some(v), false, false) = (unsafe { image.as_ref() }, state.is_null(), out.is_null()) else {
        unsafe { ErrorBuffer::write(error, "null state, image or output pointer") };
        return status::ERROR;
    };
    let plugin = unsafe { &*(state as *const T) };
    guarded(error, || {
        let n = v.width as usize * v.height as usize;
        if n > 0 && v.pixels.is_null() {
            return Err("null pixels".into());
        }
        let pixels: &[f32] = if n == 0 { &[] } else { unsafe { std::slice::from_raw_parts(v.pixels, n) } };
        let input = FeatureImage {
            name: unsafe { host_str(v.name, || "image name".into()) }?,
            path: unsafe { host_str(v.path, || "image path".into()) }?,
            width: v.width,
            height: v.height,
            pixels,
        };
        let f = plugin.extract(&input)?;
        if f.descriptors.len() != f.keypoints.len() * f.descriptor_dim {
            return Err(format!(
                "{} keypoints of dimension {} need {} descriptor bytes, got {}",
                f.keypoints.len(),
                f.descriptor_dim,
                f.keypoints.len() * f.descriptor_dim,
                f.descriptors.len()
            ));
        }
        let owner = Box::new(FeatureOutputOwner {
            keypoints: f.keypoints.iter().map(|k| [k.xy.x, k.xy.y, k.scale, k.orientation]).collect(),
            descriptors: f.descriptors,
        });
        let list = FeatureOutput {
            keypoints: owner.keypoints.as_ptr() as *const f32,
            num_keypoints: owner.keypoints.len(),
            descriptor_dim: f.descriptor_dim,
            descriptors: owner.descriptors.as_ptr(),
            owner: Box::into_raw(owner) as *mut c_void,
        };
        unsafe { out.write(list) };
        Ok(())
    })
}

/// `free_features` for a [`FeatureExtractorPlugin`].
///
/// # Safety
/// `out` is null or was filled by [`feature_extractor_extract::<T>`] and not yet freed.
pub unsafe extern "C" fn feature_extractor_free<T: FeatureExtractorPlugin>(
    _state: *const c_void,
    out: *mut FeatureOutput,
) {
    let Some(out) = (unsafe { out.as_mut() }) else { return };
    unsafe { drop_owner::<FeatureOutputOwner>(out.owner) };
    *out = FeatureOutput {
        keypoints: std::ptr::null(),
        num_keypoints: 0,
        descriptor_dim: 0,
        descriptors: std::ptr::null(),
        owner: std::ptr::null_mut(),
    };
}

/// What a [`TrackList`]'s `owner` holds.
struct TrackListOwner {
    observations: Vec<TrackObservationView>,
    offsets: Vec<usize>,
}

/// `track` for a [`TrackerPlugin`].
///
/// # Safety
/// `state` was returned by [`plugin_create::<T>`]; `images` points to `num_images` valid views
/// (strings NUL-terminated) and `queries` to `2 × num_queries` doubles; `out` is writable.
pub unsafe extern "C" fn tracker_track<T: TrackerPlugin>(
    state: *const c_void,
    images: *const StarImageView,
    num_images: usize,
    queries: *const f64,
    num_queries: usize,
    out: *mut TrackList,
    error: *mut ErrorBuffer,
) -> i32 {
    if state.is_null()
        || out.is_null()
        || (images.is_null() && num_images > 0)
        || (queries.is_null() && num_queries > 0)
    {
        unsafe { ErrorBuffer::write(error, "null state, images, queries or output pointer") };
        return status::ERROR;
    }
    let plugin = unsafe { &*(state as *const T) };
    guarded(error, || {
        let inputs = unsafe { star_images(images, num_images) }?;
        let queries: &[[f64; 2]] = if num_queries == 0 {
            &[]
        } else {
            unsafe { std::slice::from_raw_parts(queries as *const [f64; 2], num_queries) }
        };
        let tracks = plugin.track(&inputs, queries)?;
        let mut owner = Box::new(TrackListOwner {
            observations: Vec::with_capacity(tracks.iter().map(Vec::len).sum()),
            offsets: Vec::with_capacity(tracks.len() + 1),
        });
        owner.offsets.push(0);
        for t in &tracks {
            owner.observations.extend(t.iter().map(|&(image_id, [x, y])| TrackObservationView { image_id, x, y }));
            owner.offsets.push(owner.observations.len());
        }
        let list = TrackList {
            observations: owner.observations.as_ptr(),
            num_observations: owner.observations.len(),
            track_offsets: owner.offsets.as_ptr(),
            num_tracks: tracks.len(),
            owner: Box::into_raw(owner) as *mut c_void,
        };
        unsafe { out.write(list) };
        Ok(())
    })
}

/// `free_tracks` for a [`TrackerPlugin`].
///
/// # Safety
/// `out` is null or was filled by [`tracker_track::<T>`] and not yet freed.
pub unsafe extern "C" fn tracker_free<T: TrackerPlugin>(_state: *const c_void, out: *mut TrackList) {
    let Some(out) = (unsafe { out.as_mut() }) else { return };
    unsafe { drop_owner::<TrackListOwner>(out.owner) };
    *out = TrackList {
        observations: std::ptr::null(),
        num_observations: 0,
        track_offsets: std::ptr::null(),
        num_tracks: 0,
        owner: std::ptr::null_mut(),
    };
}

/// Exports a [`LossPlugin`] type as a gluemap plugin: generates the descriptor, the vtable and the
/// `gluemap_plugin_entry` symbol. Use once per `cdylib`:
///
/// ```ignore
/// gluemap_core::export_loss_plugin!(GemanMcClure, c"geman_mcclure", c"Geman-McClure robust loss");
/// ```
#[macro_export]
macro_rules! export_loss_plugin {
    ($ty:ty, $name:expr, $description:expr) => {
        $crate::__export_plugin!(
            $ty,
            $name,
            $description,
            ROBUST_LOSS,
            $crate::plugin::abi::LossVTable,
            $crate::plugin::abi::LossVTable {
                struct_size: ::std::mem::size_of::<$crate::plugin::abi::LossVTable>() as u32,
                evaluate: $crate::plugin::abi::loss_evaluate::<$ty>,
            }
        );
    };
}

/// Exports a [`RetrieverPlugin`] type as a gluemap plugin (kind 3); see [`export_loss_plugin!`].
#[macro_export]
macro_rules! export_retriever_plugin {
    ($ty:ty, $name:expr, $description:expr) => {
        $crate::__export_plugin!(
            $ty,
            $name,
            $description,
            RETRIEVER,
            $crate::plugin::abi::RetrieverVTable,
            $crate::plugin::abi::RetrieverVTable {
                struct_size: ::std::mem::size_of::<$crate::plugin::abi::RetrieverVTable>() as u32,
                candidate_pairs: $crate::plugin::abi::retriever_candidate_pairs::<$ty>,
                free_pairs: $crate::plugin::abi::retriever_free_pairs::<$ty>,
            }
        );
    };
}

/// Exports a [`PairScorerPlugin`] type as a gluemap plugin (kind 4); see [`export_loss_plugin!`].
#[macro_export]
macro_rules! export_pair_scorer_plugin {
    ($ty:ty, $name:expr, $description:expr) => {
        $crate::__export_plugin!(
            $ty,
            $name,
            $description,
            PAIR_SCORER,
            $crate::plugin::abi::PairScorerVTable,
            $crate::plugin::abi::PairScorerVTable {
                struct_size: ::std::mem::size_of::<$crate::plugin::abi::PairScorerVTable>() as u32,
                score: $crate::plugin::abi::pair_scorer_score::<$ty>,
            }
        );
    };
}

/// Exports a [`LocalReconstructorPlugin`] type as a gluemap plugin (kind 5); see
/// [`export_loss_plugin!`].
#[macro_export]
macro_rules! export_local_reconstructor_plugin {
    ($ty:ty, $name:expr, $description:expr) => {
        $crate::__export_plugin!(
            $ty,
            $name,
            $description,
            LOCAL_RECONSTRUCTOR,
            $crate::plugin::abi::LocalReconstructorVTable,
            $crate::plugin::abi::LocalReconstructorVTable {
                struct_size: ::std::mem::size_of::<$crate::plugin::abi::LocalReconstructorVTable>() as u32,
                reconstruct: $crate::plugin::abi::local_reconstructor_reconstruct::<$ty>,
                free_star: $crate::plugin::abi::local_reconstructor_free_star::<$ty>,
            }
        );
    };
}

/// Exports a [`FeatureExtractorPlugin`] type as a gluemap plugin (kind 2); see
/// [`export_loss_plugin!`].
#[macro_export]
macro_rules! export_feature_extractor_plugin {
    ($ty:ty, $name:expr, $description:expr) => {
        $crate::__export_plugin!(
            $ty,
            $name,
            $description,
            FEATURE_EXTRACTOR,
            $crate::plugin::abi::FeatureExtractorVTable,
            $crate::plugin::abi::FeatureExtractorVTable {
                struct_size: ::std::mem::size_of::<$crate::plugin::abi::FeatureExtractorVTable>() as u32,
                extract: $crate::plugin::abi::feature_extractor_extract::<$ty>,
                free_features: $crate::plugin::abi::feature_extractor_free::<$ty>,
            }
        );
    };
}

/// Exports a [`TrackerPlugin`] type as a gluemap plugin (kind 6); see [`export_loss_plugin!`].
#[macro_export]
macro_rules! export_tracker_plugin {
    ($ty:ty, $name:expr, $description:expr) => {
        $crate::__export_plugin!(
            $ty,
            $name,
            $description,
            TRACKER,
            $crate::plugin::abi::TrackerVTable,
            $crate::plugin::abi::TrackerVTable {
                struct_size: ::std::mem::size_of::<$crate::plugin::abi::TrackerVTable>() as u32,
                track: $crate::plugin::abi::tracker_track::<$ty>,
                free_tracks: $crate::plugin::abi::tracker_free::<$ty>,
            }
        );
    };
}

/// The descriptor and `gluemap_plugin_entry` around one kind's vtable (used by the
/// `export_*_plugin!` macros).
#[doc(hidden)]
#[macro_export]
macro_rules! __export_plugin {
    ($ty:ty, $name:expr, $description:expr, $kind:ident, $vtable_ty:ty, $vtable:expr) => {
        const _: () = {
            static GLUEMAP_VTABLE: $vtable_ty = $vtable;
            static GLUEMAP_PLUGIN_DESCRIPTOR: $crate::plugin::abi::PluginDescriptor =
                $crate::plugin::abi::PluginDescriptor {
                    abi_version: $crate::plugin::abi::ABI_VERSION,
                    struct_size: ::std::mem::size_of::<$crate::plugin::abi::PluginDescriptor>() as u32,
                    kind: $crate::plugin::abi::kind::$kind,
                    name: ($name as &'static ::std::ffi::CStr).as_ptr(),
                    description: ($description as &'static ::std::ffi::CStr).as_ptr(),
                    create: $crate::plugin::abi::plugin_create::<$ty>,
                    destroy: $crate::plugin::abi::plugin_destroy::<$ty>,
                    vtable: &GLUEMAP_VTABLE as *const $vtable_ty as *const ::std::ffi::c_void,
                };
            #[unsafe(no_mangle)]
            pub extern "C" fn gluemap_plugin_entry() -> *const $crate::plugin::abi::PluginDescriptor {
                &GLUEMAP_PLUGIN_DESCRIPTOR
            }
        };
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::CString;

    /// One test plugin of both kinds; `mode` picks its behaviour.
    struct Probe {
        mode: String,
    }

    impl PluginState for Probe {
        fn create(config: &toml::Table) -> Result<Self, String> {
            Ok(Self { mode: config.get("mode").and_then(|v| v.as_str()).unwrap_or("ok").to_string() })
        }
    }

    impl RetrieverPlugin for Probe {
        fn candidate_pairs(&self, images: &[RetrievalImage<'_>]) -> Result<Vec<(u32, u32)>, String> {
            match self.mode.as_str() {
                "err" => Err("no pairs today".into()),
                "panic" => panic!("retriever bug"),
                // Pairs each image with the next; the keypoint count and name must arrive intact.
                _ => Ok(images
                    .windows(2)
                    .filter(|w| w[0].keypoints.len() == 2 && w[0].name.starts_with("im"))
                    .map(|w| (w[0].image_id, w[1].image_id))
                    .collect()),
            }
        }
    }

    impl PairScorerPlugin for Probe {
        fn score(&self, evidence: &[PairEvidenceView]) -> Result<Vec<f64>, String> {
            match self.mode.as_str() {
                "short" => Ok(vec![0.5]),
                "panic" => panic!("scorer bug"),
                _ => Ok(evidence.iter().map(|e| e.num_inliers as f64 / e.num_matches.max(1) as f64).collect()),
            }
        }
    }

    impl FeatureExtractorPlugin for Probe {
        fn extract(&self, image: &FeatureImage<'_>) -> Result<crate::pipeline::stages::Features, String> {
            use crate::pipeline::stages::{Features, Keypoint};
            // One keypoint per pixel brighter than 0.5, its descriptor the pixel index.
            let mut f = Features { descriptor_dim: 2, ..Features::default() };
            for (k, &v) in image.pixels.iter().enumerate() {
                if v > 0.5 {
                    let (x, y) = ((k as u32 % image.width) as f32 + 0.5, (k as u32 / image.width) as f32 + 0.5);
                    f.keypoints.push(Keypoint { xy: nalgebra::Vector2::new(x, y), scale: 1.0, orientation: 0.0 });
                    f.descriptors.extend([k as u8, image.name.len() as u8]);
                }
            }
            match self.mode.as_str() {
                "short" => f.descriptors.pop().map(|_| f).ok_or_else(|| "no keypoints".into()),
                "panic" => panic!("extractor bug"),
                _ => Ok(f),
            }
        }
    }

    impl TrackerPlugin for Probe {
        fn track(&self, images: &[StarImage<'_>], queries: &[[f64; 2]]) -> Result<Vec<Vec<(u32, [f64; 2])>>, String> {
            if self.mode == "panic" {
                panic!("tracker bug");
            }
            // Query q is seen in the first q + 1 images, shifted by the image's index.
            Ok(queries
                .iter()
                .enumerate()
                .map(|(q, &[x, y])| {
                    images.iter().take(q + 1).enumerate().map(|(k, im)| (im.image_id, [x + k as f64, y])).collect()
                })
                .collect())
        }
    }

    fn create(mode: &str) -> *mut c_void {
        let cfg = CString::new(format!("mode = \"{mode}\"")).unwrap();
        let state = unsafe { plugin_create::<Probe>(cfg.as_ptr(), std::ptr::null_mut()) };
        assert!(!state.is_null());
        state
    }

    fn with_error<R>(f: impl FnOnce(*mut ErrorBuffer) -> R) -> (R, String) {
        let mut storage = vec![0 as c_char; 256];
        let mut buf = ErrorBuffer { data: storage.as_mut_ptr(), capacity: storage.len() };
        let r = f(&mut buf);
        (r, unsafe { CStr::from_ptr(storage.as_ptr()) }.to_string_lossy().into_owned())
    }

    fn images(names: &[CString], keypoints: &[[f32; 4]]) -> Vec<RetrievalImageView> {
        names
            .iter()
            .enumerate()
            .map(|(k, n)| RetrievalImageView {
                image_id: 10 + k as u32,
                name: n.as_ptr(),
                num_keypoints: keypoints.len(),
                keypoints: keypoints.as_ptr() as *const f32,
                descriptor_dim: 0,
                descriptors: std::ptr::null(),
            })
            .collect()
    }

    #[test]
    fn retriever_entry_points_round_trip_errors_and_panics() {
        let names: Vec<CString> = ["im0", "im1", "im2"].iter().map(|n| CString::new(*n).unwrap()).collect();
        let kp = [[1.5f32, 2.5, 1.0, 0.0], [3.5, 4.5, 2.0, 0.5]];
        let views = images(&names, &kp);
        let state = create("ok");
        let mut list = PairList { pairs: std::ptr::null_mut(), len: 0 };
        let (code, _) = with_error(|e| unsafe {
            retriever_candidate_pairs::<Probe>(state, views.as_ptr(), views.len(), &mut list, e)
        });
        assert_eq!(code, status::OK);
        let got: Vec<ImagePairView> = unsafe { std::slice::from_raw_parts(list.pairs, list.len) }.to_vec();
        assert_eq!(
            got,
            vec![ImagePairView { image_id1: 10, image_id2: 11 }, ImagePairView { image_id1: 11, image_id2: 12 }]
        );
        unsafe { retriever_free_pairs::<Probe>(state, &mut list) };
        assert!(list.pairs.is_null() && list.len == 0);
        unsafe { plugin_destroy::<Probe>(state) };

        for (mode, want_code, want_msg) in
            [("err", status::ERROR, "no pairs today"), ("panic", status::PANIC, "retriever bug")]
        {
            let state = create(mode);
            let mut list = PairList { pairs: std::ptr::null_mut(), len: 0 };
            let (code, msg) = with_error(|e| unsafe {
                retriever_candidate_pairs::<Probe>(state, views.as_ptr(), views.len(), &mut list, e)
            });
            assert_eq!(code, want_code, "{mode}");
            assert!(msg.contains(want_msg), "{mode}: {msg}");
            assert!(list.pairs.is_null(), "{mode}: nothing to free");
            unsafe { plugin_destroy::<Probe>(state) };
        }
    }

    #[test]
    fn pair_scorer_entry_points_check_counts_and_catch_panics() {
        let evidence = [PairEvidenceView {
            image_id1: 1,
            image_id2: 2,
            num_matches: 100,
            num_inliers: 50,
            has_pose: 0,
            rotation_wxyz: [1.0, 0.0, 0.0, 0.0],
            translation: [0.0; 3],
            name1: c"a.png".as_ptr(),
            name2: std::ptr::null(),
        }; 3];
        let mut scores = [f64::NAN; 3];
        let state = create("ok");
        let (code, _) =
            with_error(|e| unsafe { pair_scorer_score::<Probe>(state, evidence.as_ptr(), 3, scores.as_mut_ptr(), e) });
        assert_eq!(code, status::OK);
        assert_eq!(scores, [0.5; 3]);
        unsafe { plugin_destroy::<Probe>(state) };
        for (mode, want_code, want_msg) in
            [("short", status::ERROR, "1 scores for 3 pairs"), ("panic", status::PANIC, "scorer bug")]
        {
            let state = create(mode);
            let (code, msg) = with_error(|e| unsafe {
                pair_scorer_score::<Probe>(state, evidence.as_ptr(), 3, scores.as_mut_ptr(), e)
            });
            assert_eq!((code, msg.contains(want_msg)), (want_code, true), "{mode}: {msg}");
            unsafe { plugin_destroy::<Probe>(state) };
        }
    }

    #[test]
    fn feature_extractor_entry_points_copy_the_image_and_check_descriptor_sizes() {
        let pixels = [0.0f32, 0.9, 0.2, 0.7, 0.6, 0.1];
        let image = FeatureImageView {
            name: c"abc.png".as_ptr(),
            path: std::ptr::null(),
            width: 3,
            height: 2,
            pixels: pixels.as_ptr(),
        };
        let empty = || FeatureOutput {
            keypoints: std::ptr::null(),
            num_keypoints: 0,
            descriptor_dim: 0,
            descriptors: std::ptr::null(),
            owner: std::ptr::null_mut(),
        };
        let state = create("ok");
        let mut out = empty();
        let (code, _) = with_error(|e| unsafe { feature_extractor_extract::<Probe>(state, &image, &mut out, e) });
        assert_eq!(code, status::OK);
        let kp = unsafe { std::slice::from_raw_parts(out.keypoints as *const [f32; 4], out.num_keypoints) };
        assert_eq!(kp, &[[1.5, 0.5, 1.0, 0.0], [0.5, 1.5, 1.0, 0.0], [1.5, 1.5, 1.0, 0.0]]);
        let desc = unsafe { std::slice::from_raw_parts(out.descriptors, out.num_keypoints * out.descriptor_dim) };
        assert_eq!(desc, &[1, 7, 3, 7, 4, 7]);
        unsafe { feature_extractor_free::<Probe>(state, &mut out) };
        assert!(out.owner.is_null() && out.num_keypoints == 0);
        unsafe { plugin_destroy::<Probe>(state) };
        for (mode, want_code, want_msg) in
            [("short", status::ERROR, "need 6 descriptor bytes, got 5"), ("panic", status::PANIC, "extractor bug")]
        {
            let state = create(mode);
            let mut out = empty();
            let (code, msg) = with_error(|e| unsafe { feature_extractor_extract::<Probe>(state, &image, &mut out, e) });
            assert_eq!((code, msg.contains(want_msg)), (want_code, true), "{mode}: {msg}");
            assert!(out.owner.is_null(), "{mode}: nothing to free");
            unsafe { plugin_destroy::<Probe>(state) };
        }
    }

    #[test]
    fn tracker_entry_points_flatten_tracks_with_offsets() {
        let names: Vec<CString> = ["c.png", "m.png", "n.png"].iter().map(|n| CString::new(*n).unwrap()).collect();
        let views: Vec<StarImageView> = names
            .iter()
            .enumerate()
            .map(|(k, n)| StarImageView {
                image_id: 5 + k as u32,
                camera_id: 1,
                name: n.as_ptr(),
                path: std::ptr::null(),
                width: 64,
                height: 48,
                prior_focal_length: 0.0,
            })
            .collect();
        let queries = [10.5f64, 20.5, 30.5, 40.5];
        let empty = || TrackList {
            observations: std::ptr::null(),
            num_observations: 0,
            track_offsets: std::ptr::null(),
            num_tracks: 0,
            owner: std::ptr::null_mut(),
        };
        let state = create("ok");
        let mut out = empty();
        let (code, _) = with_error(|e| unsafe {
            tracker_track::<Probe>(state, views.as_ptr(), views.len(), queries.as_ptr(), 2, &mut out, e)
        });
        assert_eq!(code, status::OK);
        assert_eq!(out.num_tracks, 2);
        let offsets = unsafe { std::slice::from_raw_parts(out.track_offsets, out.num_tracks + 1) };
        assert_eq!(offsets, &[0, 1, 3]);
        let obs = unsafe { std::slice::from_raw_parts(out.observations, out.num_observations) };
        assert_eq!(obs[0], TrackObservationView { image_id: 5, x: 10.5, y: 20.5 });
        assert_eq!(obs[2], TrackObservationView { image_id: 6, x: 31.5, y: 40.5 });
        unsafe { tracker_free::<Probe>(state, &mut out) };
        assert!(out.owner.is_null() && out.num_tracks == 0);
        unsafe { plugin_destroy::<Probe>(state) };
        let state = create("panic");
        let mut out = empty();
        let (code, msg) = with_error(|e| unsafe {
            tracker_track::<Probe>(state, views.as_ptr(), views.len(), queries.as_ptr(), 2, &mut out, e)
        });
        assert_eq!((code, msg.contains("tracker bug")), (status::PANIC, true), "{msg}");
        unsafe { plugin_destroy::<Probe>(state) };
    }
}
