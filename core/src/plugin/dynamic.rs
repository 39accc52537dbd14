//! Loading `.so` plugins with libloading and adapting them to the stage traits.
//!
//! The host checks, in order: the file exists and loads; it exports [`abi::ENTRY_SYMBOL`];
//! the descriptor's `abi_version` equals [`abi::ABI_VERSION`] and its `struct_size` is at least
//! ours; the name is valid UTF-8; the kind is the one asked for. Libraries are never unloaded
//! (their code may still be referenced by states the pipeline holds).

use std::ffi::{c_char, c_void, CStr, CString};
use std::path::{Path, PathBuf};

use std::collections::HashMap;
use std::sync::Arc;

use nalgebra::Vector2;

use super::abi::{
    self, ErrorBuffer, FeatureExtractorVTable, FeatureImageView, FeatureOutput, LocalReconstructorVTable, LossVTable,
    PairEvidenceView, PairList, PairScorerVTable, PluginDescriptor, RetrievalImageView, RetrieverVTable, StarImageView,
    StarOutput, TrackList, TrackerVTable,
};
use super::{LocalReconstructorArgs, PluginError, PluginKind};
use crate::optim::loss::{LossError, RobustLoss};
use crate::pipeline::stages::{
    DepthMap, FeatureExtractor, Features, GrayImage, ImageFile, ImagePair, Keypoint, LocalReconstructor, PairEvidence,
    PairScorer, RetrievalInput, Retriever, StageError, Star, StarMember, StarReconstruction, Track2D, Tracker,
};
use crate::scene::{CorrespondenceGraph, Rigid3};

/// A loaded, validated plugin library.
pub struct LoadedPlugin {
    pub path: PathBuf,
    pub name: String,
    pub description: String,
    pub kind: PluginKind,
    descriptor: &'static PluginDescriptor,
    /// The states created so far, by their config text: creating the plugin again with the same
    /// options (validation, then the stage) reuses the state instead of loading a model twice.
    instances: std::sync::Mutex<Vec<(String, Arc<PluginInstance>)>>,
}

impl std::fmt::Debug for LoadedPlugin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadedPlugin")
            .field("path", &self.path)
            .field("name", &self.name)
            .field("kind", &self.kind)
            .finish()
    }
}

const ERROR_CAPACITY: usize = 16 * 1024;

fn call_with_error_buffer<R>(f: impl FnOnce(*mut ErrorBuffer) -> R) -> (R, String) {
    let mut storage = vec![0 as c_char; ERROR_CAPACITY];
    let mut buf = ErrorBuffer { data: storage.as_mut_ptr(), capacity: ERROR_CAPACITY };
    let r = f(&mut buf);
    let msg = unsafe { CStr::from_ptr(storage.as_ptr()) }.to_string_lossy().into_owned();
    (r, msg)
}

/// Loads and validates a plugin library.
pub fn load_plugin(path: &Path) -> Result<LoadedPlugin, PluginError> {
    if !path.exists() {
        return Err(PluginError::NotFound(path.to_path_buf()));
    }
    // SAFETY: loading a library runs its initializers; plugins are trusted code named by the user.
    let library = unsafe { libloading::Library::new(path) }
        .map_err(|e| PluginError::Load { path: path.to_path_buf(), message: e.to_string() })?;
    // Never unload: states and function pointers may outlive any handle we could keep.
    let library: &'static libloading::Library = Box::leak(Box::new(library));
    let entry: libloading::Symbol<'static, unsafe extern "C" fn() -> *const PluginDescriptor> =
        unsafe { library.get(abi::ENTRY_SYMBOL) }.map_err(|_| PluginError::MissingSymbol {
            path: path.to_path_buf(),
            symbol: String::from_utf8_lossy(&abi::ENTRY_SYMBOL[..abi::ENTRY_SYMBOL.len() - 1]).into_owned(),
        })?;
    let descriptor = unsafe { entry() };
    let Some(descriptor) = (unsafe { descriptor.as_ref() }) else {
        return Err(PluginError::Invalid {
            path: path.to_path_buf(),
            message: "entry returned a null descriptor".into(),
        });
    };
    if descriptor.abi_version != abi::ABI_VERSION {
        return Err(PluginError::AbiMismatch {
            path: path.to_path_buf(),
            found: descriptor.abi_version,
            expected: abi::ABI_VERSION,
        });
    }
    if (descriptor.struct_size as usize) < std::mem::size_of::<PluginDescriptor>() {
        return Err(PluginError::Invalid {
            path: path.to_path_buf(),
            message: format!(
                "descriptor is {} bytes, ABI v{} needs {}",
                descriptor.struct_size,
                abi::ABI_VERSION,
                std::mem::size_of::<PluginDescriptor>()
            ),
        });
    }
    let read_str = |p: *const c_char, what: &str| -> Result<String, PluginError> {
        if p.is_null() {
            return Err(PluginError::Invalid { path: path.to_path_buf(), message: format!("{what} is null") });
        }
        unsafe { CStr::from_ptr(p) }
            .to_str()
            .map(str::to_owned)
            .map_err(|_| PluginError::Invalid { path: path.to_path_buf(), message: format!("{what} is not UTF-8") })
    };
    let name = read_str(descriptor.name, "name")?;
    let description = read_str(descriptor.description, "description")?;
    let kind = PluginKind::from_abi(descriptor.kind).ok_or_else(|| PluginError::Invalid {
        path: path.to_path_buf(),
        message: format!("unknown plugin kind {}", descriptor.kind),
    })?;
    if descriptor.vtable.is_null() {
        return Err(PluginError::Invalid { path: path.to_path_buf(), message: "vtable is null".into() });
    }
    Ok(LoadedPlugin { path: path.to_path_buf(), name, description, kind, descriptor, instances: Default::default() })
}

impl LoadedPlugin {
    /// Errors with [`PluginError::WrongKind`] unless this plugin fills `wanted`.
    pub fn expect_kind(&self, wanted: PluginKind) -> Result<(), PluginError> {
        if self.kind != wanted {
            return Err(PluginError::WrongKind {
                path: self.path.clone(),
                name: self.name.clone(),
                found: self.kind,
                expected: wanted,
            });
        }
        Ok(())
    }

    /// Instantiates a robust loss from this plugin with its config table.
    /// The kind-specific vtable, checked to be at least as large as this ABI's.
    fn vtable<V>(&self, kind: PluginKind, what: &str) -> Result<&'static V, PluginError> {
        self.expect_kind(kind)?;
        let size = unsafe { *(self.descriptor.vtable as *const u32) } as usize;
        if size < std::mem::size_of::<V>() {
            return Err(PluginError::Invalid {
                path: self.path.clone(),
                message: format!(
                    "{what} vtable is {size} bytes, ABI v{} needs {}",
                    abi::ABI_VERSION,
                    std::mem::size_of::<V>()
                ),
            });
        }
        Ok(unsafe { &*(self.descriptor.vtable as *const V) })
    }

    /// The plugin state for a config table: the one already created with the same table (until
    /// [`Self::release_instances`]), else a new one. The ABI makes a state usable from many
    /// threads, so one state may serve every user of those options.
    fn instantiate(&self, config: &toml::Table) -> Result<Arc<PluginInstance>, PluginError> {
        let text = toml::to_string(config).unwrap_or_default();
        let mut instances = self.instances.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, instance)) = instances.iter().find(|(t, _)| *t == text) {
            return Ok(instance.clone());
        }
        let c_text = CString::new(text.clone()).map_err(|_| PluginError::Invalid {
            path: self.path.clone(),
            message: "config contains a NUL byte".into(),
        })?;
        let (state, msg) = call_with_error_buffer(|err| unsafe { (self.descriptor.create)(c_text.as_ptr(), err) });
        if state.is_null() {
            return Err(PluginError::Create { name: self.name.clone(), message: msg });
        }
        let instance = Arc::new(PluginInstance { name: self.name.clone(), state, destroy: self.descriptor.destroy });
        instances.push((text, instance.clone()));
        Ok(instance)
    }

    /// Forgets the kept states: each is destroyed once its last user is dropped (the controller
    /// calls this after the stage that used them, so that a model's memory, or a Ray cluster's
    /// actors, are not held through the later stages).
    pub fn release_instances(&self) {
        self.instances.lock().unwrap_or_else(|e| e.into_inner()).clear();
    }

    /// How many states are kept (one per distinct config table since the last release).
    pub fn kept_instances(&self) -> usize {
        self.instances.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    pub fn create_loss(&self, config: &toml::Table) -> Result<DynamicLoss, PluginError> {
        let vtable = self.vtable::<LossVTable>(PluginKind::RobustLoss, "loss")?;
        Ok(DynamicLoss { instance: self.instantiate(config)?, vtable })
    }

    pub fn create_retriever(&self, config: &toml::Table) -> Result<DynamicRetriever, PluginError> {
        let vtable = self.vtable::<RetrieverVTable>(PluginKind::Retriever, "retriever")?;
        Ok(DynamicRetriever { instance: self.instantiate(config)?, vtable })
    }

    pub fn create_pair_scorer(&self, config: &toml::Table) -> Result<DynamicPairScorer, PluginError> {
        let vtable = self.vtable::<PairScorerVTable>(PluginKind::PairScorer, "pair scorer")?;
        Ok(DynamicPairScorer { instance: self.instantiate(config)?, vtable })
    }

    /// A local reconstructor from `[local] options`; the star images it is shown are those of
    /// `args.correspondences` (none at validation time), with paths below `args.images_dir`.
    pub fn create_local_reconstructor(
        &self,
        args: &LocalReconstructorArgs<'_>,
    ) -> Result<DynamicLocalReconstructor, PluginError> {
        let vtable = self.vtable::<LocalReconstructorVTable>(PluginKind::LocalReconstructor, "local reconstructor")?;
        // The plugin resolves relative paths in its options against the config file's folder.
        let mut options = args.options.clone();
        options.entry("base_dir").or_insert_with(|| toml::Value::String(args.base_dir.to_string_lossy().into_owned()));
        let instance = self.instantiate(&options)?;
        let images = star_image_infos(args.correspondences.map(|g| &**g), args.images_dir);
        Ok(DynamicLocalReconstructor { instance, vtable, images })
    }

    /// A feature extractor from its options table (`[features] options`, with the host's keys).
    pub fn create_feature_extractor(&self, config: &toml::Table) -> Result<DynamicFeatureExtractor, PluginError> {
        let vtable = self.vtable::<FeatureExtractorVTable>(PluginKind::FeatureExtractor, "feature extractor")?;
        Ok(DynamicFeatureExtractor { instance: self.instantiate(config)?, vtable })
    }

    /// A tracker from its options table (`[local] tracker_options`, with the host's keys); the
    /// stars it tracks are of `graph` (none at validation time), images below `images_dir`, and
    /// its query candidates are the centre's keypoints in `graph`.
    pub fn create_tracker(
        &self,
        config: &toml::Table,
        graph: Option<&Arc<CorrespondenceGraph>>,
        images_dir: Option<&Path>,
    ) -> Result<DynamicTracker, PluginError> {
        let vtable = self.vtable::<TrackerVTable>(PluginKind::Tracker, "tracker")?;
        let instance = self.instantiate(config)?;
        let images = star_image_infos(graph.map(|g| &**g), images_dir);
        Ok(DynamicTracker { instance, vtable, images, graph: graph.cloned() })
    }
}

/// What the host tells star plugins (local reconstructor, tracker) about each image of `graph`.
fn star_image_infos(graph: Option<&CorrespondenceGraph>, images_dir: Option<&Path>) -> HashMap<u32, StarImageInfo> {
    let Some(graph) = graph else { return HashMap::new() };
    let c = |s: String| CString::new(s).unwrap_or_default();
    graph
        .images
        .values()
        .map(|im| {
            let cam = graph.cameras.get(&im.camera_id);
            let path = images_dir.map(|d| d.join(&im.name)).unwrap_or_default();
            let info = StarImageInfo {
                camera_id: im.camera_id,
                name: c(im.name.clone()),
                path: c(path.to_string_lossy().into_owned()),
                width: cam.map_or(0, |c| c.width as u32),
                height: cam.map_or(0, |c| c.height as u32),
                prior_focal_length: cam.filter(|c| c.has_prior_focal_length).map_or(0.0, |c| c.mean_focal_length()),
            };
            (im.image_id, info)
        })
        .collect()
}

/// The [`StarImageView`]s of a star's members (the centre first); an unknown member is an error.
fn star_views(
    images: &HashMap<u32, StarImageInfo>,
    star: &Star,
    stage: &'static str,
) -> Result<Vec<StarImageView>, StageError> {
    star.members
        .iter()
        .map(|id| {
            let info = images
                .get(id)
                .ok_or_else(|| StageError::Failed { stage, message: format!("image {id} of the star is unknown") })?;
            Ok(StarImageView {
                image_id: *id,
                camera_id: info.camera_id,
                name: info.name.as_ptr(),
                path: info.path.as_ptr(),
                width: info.width,
                height: info.height,
                prior_focal_length: info.prior_focal_length,
            })
        })
        .collect()
}

/// A plugin state, destroyed by the plugin when dropped.
struct PluginInstance {
    name: String,
    state: *mut c_void,
    destroy: unsafe extern "C" fn(*mut c_void),
}

// The ABI requires entry points to be thread-safe for one state.
unsafe impl Send for PluginInstance {}
unsafe impl Sync for PluginInstance {}

impl PluginInstance {
    /// The error of a failed call: the plugin's message, or the status code.
    fn error(&self, code: i32, msg: String) -> String {
        let what = if code == abi::status::PANIC { "panicked" } else { "failed" };
        if msg.is_empty() {
            format!("plugin {} {what} (status {code})", self.name)
        } else {
            format!("plugin {} {what}: {msg}", self.name)
        }
    }
}

impl Drop for PluginInstance {
    fn drop(&mut self) {
        unsafe { (self.destroy)(self.state) };
    }
}

pub struct DynamicLoss {
    instance: Arc<PluginInstance>,
    vtable: &'static LossVTable,
}

impl RobustLoss for DynamicLoss {
    fn evaluate(&self, s: f64) -> Result<[f64; 3], LossError> {
        let mut out = [0.0f64; 3];
        let (code, msg) = call_with_error_buffer(|err| unsafe {
            (self.vtable.evaluate)(self.instance.state, s, out.as_mut_ptr(), err)
        });
        if code == abi::status::OK {
            Ok(out)
        } else {
            Err(LossError {
                loss: self.instance.name.clone(),
                message: if msg.is_empty() { format!("status {code}") } else { msg },
            })
        }
    }

    fn describe(&self) -> String {
        format!("{} (plugin)", self.instance.name)
    }
}

impl std::fmt::Debug for DynamicLoss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DynamicLoss").field("name", &self.instance.name).finish()
    }
}

/// A retriever from a `.so` (ABI kind 3) behind the [`Retriever`] trait.
pub struct DynamicRetriever {
    instance: Arc<PluginInstance>,
    vtable: &'static RetrieverVTable,
}

impl Retriever for DynamicRetriever {
    fn name(&self) -> &str {
        &self.instance.name
    }

    fn candidate_pairs(&self, images: &[RetrievalInput<'_>]) -> Result<Vec<ImagePair>, StageError> {
        let failed = |message: String| StageError::Failed { stage: "retrieval", message };
        let names: Vec<CString> = images
            .iter()
            .map(|im| {
                CString::new(im.name).map_err(|_| failed(format!("image name {:?} contains a NUL byte", im.name)))
            })
            .collect::<Result<_, _>>()?;
        let keypoints: Vec<Vec<[f32; 4]>> = images
            .iter()
            .map(|im| im.features.keypoints.iter().map(|k| [k.xy.x, k.xy.y, k.scale, k.orientation]).collect())
            .collect();
        let views: Vec<RetrievalImageView> = images
            .iter()
            .zip(&names)
            .zip(&keypoints)
            .map(|((im, name), kp)| RetrievalImageView {
                image_id: im.image_id,
                name: name.as_ptr(),
                num_keypoints: kp.len(),
                keypoints: kp.as_ptr() as *const f32,
                descriptor_dim: im.features.descriptor_dim,
                descriptors: im.features.descriptors.as_ptr(),
            })
            .collect();
        let mut list = PairList { pairs: std::ptr::null_mut(), len: 0 };
        let (code, msg) = call_with_error_buffer(|err| unsafe {
            (self.vtable.candidate_pairs)(self.instance.state, views.as_ptr(), views.len(), &mut list, err)
        });
        if code != abi::status::OK {
            return Err(failed(self.instance.error(code, msg)));
        }
        let known: std::collections::BTreeSet<u32> = images.iter().map(|im| im.image_id).collect();
        let result: Result<Vec<ImagePair>, StageError> = if list.len == 0 || list.pairs.is_null() {
            Ok(Vec::new())
        } else {
            unsafe { std::slice::from_raw_parts(list.pairs, list.len) }
                .iter()
                .map(|p| {
                    if p.image_id1 == p.image_id2 || !known.contains(&p.image_id1) || !known.contains(&p.image_id2) {
                        Err(failed(format!(
                            "plugin {} returned the pair ({}, {}): not two distinct input images",
                            self.instance.name, p.image_id1, p.image_id2
                        )))
                    } else {
                        Ok(ImagePair::new(p.image_id1, p.image_id2))
                    }
                })
                .collect()
        };
        unsafe { (self.vtable.free_pairs)(self.instance.state, &mut list) };
        let mut pairs = result?;
        pairs.sort();
        pairs.dedup();
        Ok(pairs)
    }
}

/// A pair scorer from a `.so` (ABI kind 4) behind the [`PairScorer`] trait.
pub struct DynamicPairScorer {
    instance: Arc<PluginInstance>,
    vtable: &'static PairScorerVTable,
}

impl PairScorer for DynamicPairScorer {
    fn name(&self) -> &str {
        &self.instance.name
    }

    fn score(&self, evidence: &[PairEvidence]) -> Result<Vec<f64>, StageError> {
        // The names live until the call returns.
        let names: Vec<[CString; 2]> =
            evidence.iter().map(|e| e.names.clone().map(|n| CString::new(n).unwrap_or_default())).collect();
        let views: Vec<PairEvidenceView> = evidence
            .iter()
            .zip(&names)
            .map(|(e, [n1, n2])| {
                let (has_pose, q, t) = match &e.cam2_from_cam1 {
                    Some(p) => {
                        let q = p.rotation.quaternion();
                        (1, [q.w, q.i, q.j, q.k], [p.translation.x, p.translation.y, p.translation.z])
                    }
                    None => (0, [1.0, 0.0, 0.0, 0.0], [0.0; 3]),
                };
                PairEvidenceView {
                    image_id1: e.pair.first,
                    image_id2: e.pair.second,
                    num_matches: e.num_matches as u64,
                    num_inliers: e.num_inliers as u64,
                    has_pose,
                    rotation_wxyz: q,
                    translation: t,
                    name1: n1.as_ptr(),
                    name2: n2.as_ptr(),
                }
            })
            .collect();
        let mut scores = vec![f64::NAN; views.len()];
        let (code, msg) = call_with_error_buffer(|err| unsafe {
            (self.vtable.score)(self.instance.state, views.as_ptr(), views.len(), scores.as_mut_ptr(), err)
        });
        if code != abi::status::OK {
            return Err(StageError::Failed { stage: "pair scoring", message: self.instance.error(code, msg) });
        }
        if let Some((k, v)) = scores.iter().enumerate().find(|(_, v)| !(v.is_finite() && (0.0..=1.0).contains(*v))) {
            return Err(StageError::Failed {
                stage: "pair scoring",
                message: format!("plugin {} gave pair {k} the score {v}, not in [0, 1]", self.instance.name),
            });
        }
        Ok(scores)
    }
}

/// What the host tells a local-reconstructor plugin about one image.
struct StarImageInfo {
    camera_id: u32,
    name: CString,
    path: CString,
    width: u32,
    height: u32,
    prior_focal_length: f64,
}

/// A local reconstructor from a `.so` ([`LocalReconstructorVTable`]): the star's images go out
/// as [`StarImageView`]s, the members come back as [`abi::StarMemberView`]s and are checked
/// (ids of the star, finite poses, depth sizes) and copied before the plugin frees them.
pub struct DynamicLocalReconstructor {
    instance: Arc<PluginInstance>,
    vtable: &'static LocalReconstructorVTable,
    images: HashMap<u32, StarImageInfo>,
}

impl LocalReconstructor for DynamicLocalReconstructor {
    fn name(&self) -> &str {
        &self.instance.name
    }

    fn reconstruct(&self, star: &Star) -> Result<StarReconstruction, StageError> {
        let failed = |message: String| StageError::Failed { stage: "local", message };
        let views = star_views(&self.images, star, "local")?;
        let mut out = StarOutput { members: std::ptr::null(), len: 0, owner: std::ptr::null_mut() };
        let (code, msg) = call_with_error_buffer(|err| unsafe {
            (self.vtable.reconstruct)(self.instance.state, views.as_ptr(), views.len(), &mut out, err)
        });
        if code != abi::status::OK {
            return Err(failed(format!("star {:?}: {}", star.center(), self.instance.error(code, msg))));
        }
        let result = self.copy_members(star, &out);
        unsafe { (self.vtable.free_star)(self.instance.state, &mut out) };
        Ok(StarReconstruction { star: star.clone(), members: result.map_err(failed)? })
    }
}

impl DynamicLocalReconstructor {
    fn copy_members(&self, star: &Star, out: &StarOutput) -> Result<Vec<StarMember>, String> {
        let name = &self.instance.name;
        let views: &[abi::StarMemberView] = if out.len == 0 || out.members.is_null() {
            &[]
        } else {
            unsafe { std::slice::from_raw_parts(out.members, out.len) }
        };
        let mut seen = std::collections::BTreeSet::new();
        let mut members = Vec::with_capacity(views.len());
        for v in views {
            let id = v.image_id;
            if !star.members.contains(&id) || !seen.insert(id) {
                return Err(format!("plugin {name} returned image {id}, not a (distinct) member of the star"));
            }
            let [w, x, y, z] = v.rotation_wxyz;
            let q = nalgebra::Quaternion::new(w, x, y, z);
            let finite = v.rotation_wxyz.iter().chain(&v.translation).all(|c| c.is_finite());
            if !finite || q.norm() < 1e-9 || !(v.focal_length > 0.0 && v.focal_length.is_finite()) {
                return Err(format!("plugin {name}: image {id} has a non-finite pose or focal length"));
            }
            let depth = if v.depth_width == 0 || v.depth.is_null() || v.confidence.is_null() {
                None
            } else {
                let n = v.depth_width as usize * v.depth_height as usize;
                Some(DepthMap {
                    width: v.depth_width,
                    height: v.depth_height,
                    depth: unsafe { std::slice::from_raw_parts(v.depth, n) }.to_vec(),
                    confidence: unsafe { std::slice::from_raw_parts(v.confidence, n) }.to_vec(),
                })
            };
            members.push(StarMember {
                image_id: id,
                camera_id: self.images.get(&id).map_or(0, |i| i.camera_id),
                cam_from_star: Rigid3::new(
                    nalgebra::UnitQuaternion::from_quaternion(q),
                    nalgebra::Vector3::new(v.translation[0], v.translation[1], v.translation[2]),
                ),
                focal_length: v.focal_length,
                overlap: v.overlap.clamp(0.0, 1.0),
                triangulation_angle_deg: v.triangulation_angle_deg.is_finite().then_some(v.triangulation_angle_deg),
                depth,
            });
        }
        Ok(members)
    }
}

/// A feature extractor from a `.so` ([`FeatureExtractorVTable`]): the decoded grey image goes
/// out with the image's name and path; the features come back, are checked (finite keypoints,
/// descriptor bytes = keypoints × dimension > 0) and copied before the plugin frees them.
pub struct DynamicFeatureExtractor {
    instance: Arc<PluginInstance>,
    vtable: &'static FeatureExtractorVTable,
}

impl FeatureExtractor for DynamicFeatureExtractor {
    fn name(&self) -> &str {
        &self.instance.name
    }

    fn extract(&self, image: &GrayImage) -> Result<Features, StageError> {
        self.extract_file(image, &ImageFile { name: "", path: Path::new("") })
    }

    fn extract_file(&self, image: &GrayImage, file: &ImageFile<'_>) -> Result<Features, StageError> {
        let failed = |message: String| StageError::Failed { stage: "features", message };
        if image.data.len() != image.width as usize * image.height as usize {
            return Err(failed(format!("{}×{} image with {} pixels", image.width, image.height, image.data.len())));
        }
        let name =
            CString::new(file.name).map_err(|_| failed(format!("image name {:?} contains a NUL byte", file.name)))?;
        let path = CString::new(file.path.to_string_lossy().into_owned()).unwrap_or_default();
        let view = FeatureImageView {
            name: name.as_ptr(),
            path: path.as_ptr(),
            width: image.width,
            height: image.height,
            pixels: image.data.as_ptr(),
        };
        let mut out = FeatureOutput {
            keypoints: std::ptr::null(),
            num_keypoints: 0,
            descriptor_dim: 0,
            descriptors: std::ptr::null(),
            owner: std::ptr::null_mut(),
        };
        let (code, msg) =
            call_with_error_buffer(|err| unsafe { (self.vtable.extract)(self.instance.state, &view, &mut out, err) });
        if code != abi::status::OK {
            return Err(failed(self.instance.error(code, msg)));
        }
        let result = copy_features(&self.instance.name, &out, image);
        unsafe { (self.vtable.free_features)(self.instance.state, &mut out) };
        result.map_err(failed)
    }
}

/// Checks and copies a plugin's [`FeatureOutput`] for `image` (`name`: the plugin's, for messages).
fn copy_features(name: &str, out: &FeatureOutput, image: &GrayImage) -> Result<Features, String> {
    let n = out.num_keypoints;
    if n > 0 && (out.keypoints.is_null() || out.descriptors.is_null() || out.descriptor_dim == 0) {
        return Err(format!("plugin {name} returned {n} keypoints without descriptors"));
    }
    let raw: &[[f32; 4]] =
        if n == 0 { &[] } else { unsafe { std::slice::from_raw_parts(out.keypoints as *const [f32; 4], n) } };
    let (w, h) = (image.width as f32, image.height as f32);
    let mut keypoints = Vec::with_capacity(n);
    for (k, &[x, y, scale, orientation]) in raw.iter().enumerate() {
        if !(x.is_finite() && y.is_finite() && scale.is_finite() && orientation.is_finite())
            || !(0.0..=w).contains(&x)
            || !(0.0..=h).contains(&y)
        {
            return Err(format!(
                "plugin {name}: keypoint {k} ({x}, {y}) is not finite or lies outside the {w}×{h} image"
            ));
        }
        keypoints.push(Keypoint { xy: Vector2::new(x, y), scale, orientation });
    }
    let bytes = n * out.descriptor_dim;
    let descriptors =
        if bytes == 0 { Vec::new() } else { unsafe { std::slice::from_raw_parts(out.descriptors, bytes) }.to_vec() };
    // An image without keypoints may come back with dimension 0; the database needs one ≥ 1.
    Ok(Features { keypoints, descriptor_dim: out.descriptor_dim.max(1), descriptors })
}

/// A tracker from a `.so` ([`TrackerVTable`]): the star's images go out as
/// [`StarImageView`]s with the centre's keypoints as query candidates; the tracks come back,
/// are checked (members of the star, finite points, at most one observation per image) and
/// copied before the plugin frees them. Tracks with fewer than two observations are dropped.
pub struct DynamicTracker {
    instance: Arc<PluginInstance>,
    vtable: &'static TrackerVTable,
    images: HashMap<u32, StarImageInfo>,
    graph: Option<Arc<CorrespondenceGraph>>,
}

impl Tracker for DynamicTracker {
    fn name(&self) -> &str {
        &self.instance.name
    }

    fn track(&self, star: &Star) -> Result<Vec<Track2D>, StageError> {
        let failed = |message: String| StageError::Failed { stage: "tracker", message };
        let views = star_views(&self.images, star, "tracker")?;
        let queries: Vec<[f64; 2]> = star
            .center()
            .and_then(|c| self.graph.as_ref()?.images.get(&c))
            .map(|im| im.keypoints.iter().map(|k| [k.x, k.y]).collect())
            .unwrap_or_default();
        let mut out = TrackList {
            observations: std::ptr::null(),
            num_observations: 0,
            track_offsets: std::ptr::null(),
            num_tracks: 0,
            owner: std::ptr::null_mut(),
        };
        let (code, msg) = call_with_error_buffer(|err| unsafe {
            (self.vtable.track)(
                self.instance.state,
                views.as_ptr(),
                views.len(),
                queries.as_ptr() as *const f64,
                queries.len(),
                &mut out,
                err,
            )
        });
        if code != abi::status::OK {
            return Err(failed(format!("star {:?}: {}", star.center(), self.instance.error(code, msg))));
        }
        let result = copy_tracks(&self.instance.name, star, &out);
        unsafe { (self.vtable.free_tracks)(self.instance.state, &mut out) };
        result.map_err(failed)
    }
}

/// Checks and copies a plugin's [`TrackList`] for `star` (`name`: the plugin's, for messages).
fn copy_tracks(name: &str, star: &Star, out: &TrackList) -> Result<Vec<Track2D>, String> {
    if out.num_tracks == 0 {
        return Ok(Vec::new());
    }
    if out.track_offsets.is_null() || (out.num_observations > 0 && out.observations.is_null()) {
        return Err(format!("plugin {name} returned {} tracks without their arrays", out.num_tracks));
    }
    let offsets = unsafe { std::slice::from_raw_parts(out.track_offsets, out.num_tracks + 1) };
    let obs: &[abi::TrackObservationView] = if out.num_observations == 0 {
        &[]
    } else {
        unsafe { std::slice::from_raw_parts(out.observations, out.num_observations) }
    };
    if offsets[0] != 0 || offsets[out.num_tracks] != obs.len() || offsets.windows(2).any(|w| w[0] > w[1]) {
        return Err(format!("plugin {name}: track offsets do not cover its {} observations", obs.len()));
    }
    let mut tracks = Vec::with_capacity(out.num_tracks);
    for (t, w) in offsets.windows(2).enumerate() {
        let mut observations = Vec::with_capacity(w[1] - w[0]);
        for o in &obs[w[0]..w[1]] {
            if !star.members.contains(&o.image_id) {
                return Err(format!(
                    "plugin {name}: track {t} observes image {}, not a member of the star",
                    o.image_id
                ));
            }
            if !(o.x.is_finite() && o.y.is_finite()) {
                return Err(format!("plugin {name}: track {t} has a non-finite point in image {}", o.image_id));
            }
            if observations.iter().any(|(id, _)| *id == o.image_id) {
                return Err(format!("plugin {name}: track {t} observes image {} twice", o.image_id));
            }
            observations.push((o.image_id, Vector2::new(o.x, o.y)));
        }
        if observations.len() >= 2 {
            tracks.push(Track2D { observations });
        }
    }
    Ok(tracks)
}

#[cfg(test)]
mod tests {
    use super::*;
    use abi::TrackObservationView;

    fn features(kp: &[[f32; 4]], dim: usize, desc: &[u8]) -> FeatureOutput {
        FeatureOutput {
            keypoints: kp.as_ptr() as *const f32,
            num_keypoints: kp.len(),
            descriptor_dim: dim,
            descriptors: if desc.is_empty() { std::ptr::null() } else { desc.as_ptr() },
            owner: std::ptr::null_mut(),
        }
    }

    #[test]
    fn plugin_features_outside_the_image_or_without_descriptors_are_refused() {
        let image = GrayImage { width: 10, height: 8, data: vec![0.0; 80] };
        let ok = [[0.5f32, 0.5, 1.0, 0.0], [10.0, 8.0, 2.0, 1.0]];
        let f = copy_features("p", &features(&ok, 2, &[1, 2, 3, 4]), &image).unwrap();
        assert_eq!((f.keypoints.len(), f.descriptor_dim, f.descriptors), (2, 2, vec![1, 2, 3, 4]));
        let outside = [[10.5f32, 0.5, 1.0, 0.0]];
        let err = copy_features("p", &features(&outside, 1, &[1]), &image).unwrap_err();
        assert!(err.contains("outside the 10×8 image"), "{err}");
        let nan = [[f32::NAN, 0.5, 1.0, 0.0]];
        assert!(copy_features("p", &features(&nan, 1, &[1]), &image).unwrap_err().contains("not finite"));
        let err = copy_features("p", &features(&ok, 0, &[]), &image).unwrap_err();
        assert!(err.contains("2 keypoints without descriptors"), "{err}");
        // No keypoints is fine, with a usable dimension.
        assert_eq!(copy_features("p", &features(&[], 0, &[]), &image).unwrap().descriptor_dim, 1);
    }

    fn tracks(obs: &[(u32, f64, f64)], offsets: &[usize]) -> Result<Vec<Track2D>, String> {
        let views: Vec<TrackObservationView> =
            obs.iter().map(|&(image_id, x, y)| TrackObservationView { image_id, x, y }).collect();
        let list = TrackList {
            observations: views.as_ptr(),
            num_observations: views.len(),
            track_offsets: offsets.as_ptr(),
            num_tracks: offsets.len() - 1,
            owner: std::ptr::null_mut(),
        };
        copy_tracks("p", &Star { members: vec![3, 5, 7] }, &list)
    }

    #[test]
    fn plugin_tracks_are_checked_against_the_star_and_their_offsets() {
        // Two tracks; the second is seen once and dropped.
        let got = tracks(&[(3, 1.0, 2.0), (5, 3.0, 4.0), (7, 5.0, 6.0)], &[0, 2, 3]).unwrap();
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].observations, vec![(3, Vector2::new(1.0, 2.0)), (5, Vector2::new(3.0, 4.0))]);
        let err = tracks(&[(3, 1.0, 2.0), (4, 3.0, 4.0)], &[0, 2]).unwrap_err();
        assert!(err.contains("observes image 4, not a member"), "{err}");
        let err = tracks(&[(3, 1.0, 2.0), (3, 3.0, 4.0)], &[0, 2]).unwrap_err();
        assert!(err.contains("observes image 3 twice"), "{err}");
        let err = tracks(&[(3, f64::INFINITY, 2.0), (5, 3.0, 4.0)], &[0, 2]).unwrap_err();
        assert!(err.contains("non-finite point"), "{err}");
        for offsets in [&[0, 1][..], &[1, 2], &[0, 2, 1, 2]] {
            let err = tracks(&[(3, 1.0, 2.0), (5, 3.0, 4.0)], offsets).unwrap_err();
            assert!(err.contains("offsets do not cover"), "{offsets:?}: {err}");
        }
    }
}
