//! The plugin host: kinds of plugins, a registry of built-ins by name, and dynamic `.so`
//! plugins loaded through one versioned C entry symbol ([`abi`]).
//!
//! A dynamic plugin and a built-in one look the same to the pipeline: both come out of the
//! [`PluginRegistry`] as trait objects (e.g. `Box<dyn RobustLoss>`).

pub mod abi;
pub mod dynamic;

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::RwLock;

use crate::optim::loss::{BuiltinLoss, LossKind, RobustLoss, ALL_LOSS_KINDS};
use crate::pipeline::config::PipelineConfig;
use crate::pipeline::stages::{FeatureExtractor, LocalReconstructor, PairScorer, Retriever, Tracker};
pub use dynamic::{load_plugin, DynamicLoss, LoadedPlugin};

/// The pipeline slots a plugin can fill (ARCHITECTURE.md, "Plugins").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PluginKind {
    RobustLoss,
    FeatureExtractor,
    Retriever,
    PairScorer,
    LocalReconstructor,
    Tracker,
}

pub const ALL_PLUGIN_KINDS: [PluginKind; 6] = [
    PluginKind::FeatureExtractor,
    PluginKind::Retriever,
    PluginKind::PairScorer,
    PluginKind::LocalReconstructor,
    PluginKind::Tracker,
    PluginKind::RobustLoss,
];

impl PluginKind {
    pub fn from_abi(v: u32) -> Option<Self> {
        Some(match v {
            abi::kind::ROBUST_LOSS => Self::RobustLoss,
            abi::kind::FEATURE_EXTRACTOR => Self::FeatureExtractor,
            abi::kind::RETRIEVER => Self::Retriever,
            abi::kind::PAIR_SCORER => Self::PairScorer,
            abi::kind::LOCAL_RECONSTRUCTOR => Self::LocalReconstructor,
            abi::kind::TRACKER => Self::Tracker,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::RobustLoss => "robust-loss",
            Self::FeatureExtractor => "feature-extractor",
            Self::Retriever => "retriever",
            Self::PairScorer => "pair-scorer",
            Self::LocalReconstructor => "local-reconstructor",
            Self::Tracker => "tracker",
        }
    }
}

impl fmt::Display for PluginKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PluginError {
    #[error("plugin file {0} does not exist")]
    NotFound(PathBuf),
    #[error("cannot load plugin {path}: {message}")]
    Load { path: PathBuf, message: String },
    #[error("{path} is not a gluemap plugin: it does not export the symbol '{symbol}'")]
    MissingSymbol { path: PathBuf, symbol: String },
    #[error("plugin {path} was built for plugin ABI version {found}, this gluemap speaks version {expected}; rebuild the plugin against this gluemap")]
    AbiMismatch { path: PathBuf, found: u32, expected: u32 },
    #[error("plugin {path} is malformed: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("plugin '{name}' ({path}) is a {found} plugin, but a {expected} was asked for")]
    WrongKind { path: PathBuf, name: String, found: PluginKind, expected: PluginKind },
    #[error("plugin '{name}' refused its configuration: {message}")]
    Create { name: String, message: String },
    #[error("no {kind} named '{name}' (available: {available})")]
    UnknownName { kind: PluginKind, name: String, available: String },
    #[error("two plugins are named '{name}' ({first} and {second})")]
    DuplicateName { name: String, first: String, second: String },
    #[error("{0}")]
    BadOption(String),
}

/// One row of `gluemap plugins list`.
#[derive(Debug, Clone, PartialEq)]
pub struct PluginInfo {
    pub kind: PluginKind,
    pub name: String,
    pub description: String,
    /// None for built-ins.
    pub path: Option<PathBuf>,
}

/// The option keys the host adds to a plugin's options table (see [`plugin_options`]): a plugin
/// that refuses unknown keys accepts these.
pub const HOST_OPTION_KEYS: &[&str] = &["base_dir", "images_dir"];

/// A plugin's options table plus what the host adds: `base_dir` (the config file's folder, for
/// relative paths) and `images_dir` (the run's image folder, resolved; absent for a database
/// import), unless the table sets them itself.
fn plugin_options(options: &toml::Table, cfg: &PipelineConfig) -> toml::Table {
    let mut out = options.clone();
    let text = |p: &Path| toml::Value::String(p.to_string_lossy().into_owned());
    out.entry("base_dir").or_insert_with(|| text(&cfg.base_dir));
    if !cfg.run.images.as_os_str().is_empty() {
        out.entry("images_dir").or_insert_with(|| text(&cfg.resolve(&cfg.run.images)));
    }
    out
}

/// Built-in plugins by name, plus the dynamic plugins a config loaded.
#[derive(Debug, Default)]
pub struct PluginRegistry {
    dynamic: Vec<LoadedPlugin>,
}

impl PluginRegistry {
    /// A registry with the built-ins only.
    pub fn new() -> Self {
        Self::default()
    }

    /// Loads each `.so` (paths relative to `base_dir` when not absolute).
    pub fn with_dynamic(paths: &[PathBuf], base_dir: &Path) -> Result<Self, PluginError> {
        let mut reg = Self::new();
        for p in paths {
            let full = if p.is_absolute() { p.clone() } else { base_dir.join(p) };
            reg.load(&full)?;
        }
        Ok(reg)
    }

    /// Loads one dynamic plugin; its name must not clash with a built-in or another plugin.
    pub fn load(&mut self, path: &Path) -> Result<&LoadedPlugin, PluginError> {
        let plugin = load_plugin(path)?;
        if let Some(other) = self.list().into_iter().find(|i| i.kind == plugin.kind && i.name == plugin.name) {
            return Err(PluginError::DuplicateName {
                name: plugin.name,
                first: other.path.map(|p| p.display().to_string()).unwrap_or_else(|| "built-in".into()),
                second: path.display().to_string(),
            });
        }
        self.dynamic.push(plugin);
        Ok(self.dynamic.last().expect("just pushed"))
    }

    /// Every plugin known, built-ins first.
    pub fn list(&self) -> Vec<PluginInfo> {
        let mut out: Vec<PluginInfo> = builtin_plugins();
        out.extend(self.dynamic.iter().map(|p| PluginInfo {
            kind: p.kind,
            name: p.name.clone(),
            description: p.description.clone(),
            path: Some(p.path.clone()),
        }));
        out
    }

    /// A local reconstructor by name: a built-in registered with [`register_builtin`], or a
    /// loaded plugin (created from `[local] options`; it reads the star's images from
    /// `args.images_dir` by the names in `args.correspondences`).
    pub fn create_local_reconstructor(
        &self,
        name: &str,
        args: &LocalReconstructorArgs<'_>,
    ) -> Result<Box<dyn LocalReconstructor>, PluginError> {
        if let Some(p) = self.find_dynamic(PluginKind::LocalReconstructor, name) {
            return p.create_local_reconstructor(args).map(|r| Box::new(r) as Box<dyn LocalReconstructor>);
        }
        match self.find_builtin(PluginKind::LocalReconstructor, name)? {
            BuiltinFactory::LocalReconstructor(create) => create(args),
            _ => unreachable!("find_builtin returns the asked kind"),
        }
    }

    /// A feature extractor by name: a built-in registered with [`register_builtin`], or a loaded
    /// plugin (created from `[features] options`).
    pub fn create_feature_extractor(
        &self,
        name: &str,
        cfg: &PipelineConfig,
    ) -> Result<Box<dyn FeatureExtractor>, PluginError> {
        if let Some(p) = self.find_dynamic(PluginKind::FeatureExtractor, name) {
            let options = plugin_options(&cfg.features.options, cfg);
            return p.create_feature_extractor(&options).map(|r| Box::new(r) as Box<dyn FeatureExtractor>);
        }
        match self.find_builtin(PluginKind::FeatureExtractor, name)? {
            BuiltinFactory::FeatureExtractor(create) => create(cfg),
            _ => unreachable!("find_builtin returns the asked kind"),
        }
    }

    /// A retriever by name: a built-in registered with [`register_builtin`], or a loaded plugin
    /// (created from `[retrieval] options`).
    pub fn create_retriever(&self, name: &str, cfg: &PipelineConfig) -> Result<Box<dyn Retriever>, PluginError> {
        if let Some(p) = self.find_dynamic(PluginKind::Retriever, name) {
            let options = plugin_options(&cfg.retrieval.options, cfg);
            return p.create_retriever(&options).map(|r| Box::new(r) as Box<dyn Retriever>);
        }
        match self.find_builtin(PluginKind::Retriever, name)? {
            BuiltinFactory::Retriever(create) => create(cfg),
            _ => unreachable!("find_builtin returns the asked kind"),
        }
    }

    /// A pair scorer by name: a built-in registered with [`register_builtin`], or a loaded
    /// plugin (created from `[pair_scoring] options`).
    pub fn create_pair_scorer(&self, name: &str, cfg: &PipelineConfig) -> Result<Box<dyn PairScorer>, PluginError> {
        if let Some(p) = self.find_dynamic(PluginKind::PairScorer, name) {
            let options = plugin_options(&cfg.pair_scoring.options, cfg);
            return p.create_pair_scorer(&options).map(|r| Box::new(r) as Box<dyn PairScorer>);
        }
        match self.find_builtin(PluginKind::PairScorer, name)? {
            BuiltinFactory::PairScorer(create) => create(cfg),
            _ => unreachable!("find_builtin returns the asked kind"),
        }
    }

    /// A loaded plugin of this kind and name (names never clash with built-ins, see [`Self::load`]).
    fn find_dynamic(&self, kind: PluginKind, name: &str) -> Option<&LoadedPlugin> {
        self.dynamic.iter().find(|p| p.kind == kind && p.name == name)
    }

    /// A tracker by name: a built-in registered with [`register_builtin`], or a loaded plugin
    /// (created from `[local] tracker_options`; it tracks the stars of `graph`, whose images it
    /// reads below `[run] images`, from the centre's keypoints; `graph` is None at validation).
    /// `none` is not a plugin but the absence of one, so callers check for it first.
    pub fn create_tracker(
        &self,
        name: &str,
        cfg: &PipelineConfig,
        graph: Option<&std::sync::Arc<crate::scene::CorrespondenceGraph>>,
    ) -> Result<Box<dyn Tracker>, PluginError> {
        if let Some(p) = self.find_dynamic(PluginKind::Tracker, name) {
            let options = plugin_options(&cfg.local.tracker_options, cfg);
            let images_dir = (!cfg.run.images.as_os_str().is_empty()).then(|| cfg.resolve(&cfg.run.images));
            return p.create_tracker(&options, graph, images_dir.as_deref()).map(|t| Box::new(t) as Box<dyn Tracker>);
        }
        match self.find_builtin(PluginKind::Tracker, name)? {
            BuiltinFactory::Tracker(create) => create(cfg),
            _ => unreachable!("find_builtin returns the asked kind"),
        }
    }

    /// The loaded plugins (in load order).
    pub fn loaded(&self) -> &[LoadedPlugin] {
        &self.dynamic
    }

    /// Forgets the states kept for the loaded plugins of `kind` (see
    /// [`LoadedPlugin::release_instances`]): the next creation starts a new one.
    pub fn release_instances(&self, kind: PluginKind) {
        self.dynamic.iter().filter(|p| p.kind == kind).for_each(LoadedPlugin::release_instances);
    }

    /// Whether a plugin of this kind and name is known (built-in or loaded).
    pub fn has(&self, kind: PluginKind, name: &str) -> bool {
        self.list().iter().any(|i| i.kind == kind && i.name == name)
    }

    /// Whether `name` of `kind` comes from a loaded `.so` (not a built-in).
    pub fn is_dynamic(&self, kind: PluginKind, name: &str) -> bool {
        self.find_dynamic(kind, name).is_some()
    }

    fn find_builtin(&self, kind: PluginKind, name: &str) -> Result<BuiltinFactory, PluginError> {
        let builtins = BUILTINS.read().unwrap_or_else(|e| e.into_inner());
        if let Some(b) = builtins.iter().find(|b| b.factory.kind() == kind && b.name == name) {
            return Ok(b.factory);
        }
        let available: Vec<String> = self.list().into_iter().filter(|i| i.kind == kind).map(|i| i.name).collect();
        Err(PluginError::UnknownName {
            kind,
            name: name.to_string(),
            available: if available.is_empty() { "none registered".into() } else { available.join(", ") },
        })
    }

    /// A robust loss by name: a built-in (`trivial`, `huber`, …) or a loaded plugin.
    /// `scale` is passed to built-ins and, as `scale = …`, to plugins (merged into `options`).
    pub fn create_loss(
        &self,
        name: &str,
        scale: f64,
        options: &toml::Table,
    ) -> Result<Box<dyn RobustLoss>, PluginError> {
        if let Ok(kind) = name.parse::<LossKind>() {
            return BuiltinLoss::new(kind, scale)
                .map(|l| Box::new(l) as Box<dyn RobustLoss>)
                .map_err(PluginError::BadOption);
        }
        if let Some(p) = self.find_dynamic(PluginKind::RobustLoss, name) {
            let mut cfg = options.clone();
            cfg.entry("scale").or_insert(toml::Value::Float(scale));
            return p.create_loss(&cfg).map(|l| Box::new(l) as Box<dyn RobustLoss>);
        }
        let available: Vec<String> =
            self.list().into_iter().filter(|i| i.kind == PluginKind::RobustLoss).map(|i| i.name).collect();
        Err(PluginError::UnknownName {
            kind: PluginKind::RobustLoss,
            name: name.to_string(),
            available: available.join(", "),
        })
    }
}

/// What a built-in local reconstructor is created from: the `[local] options` table of the
/// config (backend-specific keys), the config file's directory (relative paths in the options
/// are relative to it), the run's seed (`[run] seed`) and, when the pipeline has run its front
/// end, the verified correspondences (the classical reconstructor builds its stars from them;
/// learned backends ignore them).
#[derive(Debug, Clone, Copy)]
pub struct LocalReconstructorArgs<'a> {
    pub options: &'a toml::Table,
    pub base_dir: &'a Path,
    pub seed: u64,
    pub correspondences: Option<&'a std::sync::Arc<crate::scene::CorrespondenceGraph>>,
    /// The run's image folder (`[run] images`, resolved), where learned backends read the
    /// images of a star (names from the correspondences); None for a database import.
    pub images_dir: Option<&'a Path>,
}

/// Creates a local reconstructor from its options; refusals are [`PluginError::Create`] /
/// [`PluginError::BadOption`].
pub type LocalReconstructorFactory =
    fn(&LocalReconstructorArgs<'_>) -> Result<Box<dyn LocalReconstructor>, PluginError>;

/// Creates a plugin of a config-driven slot from the whole configuration (each plugin reads the
/// sections it needs, e.g. SIFT reads `[features]`).
pub type ConfigFactory<T> = fn(&PipelineConfig) -> Result<Box<T>, PluginError>;

/// How a built-in plugin is created, by slot.
#[derive(Clone, Copy)]
pub enum BuiltinFactory {
    FeatureExtractor(ConfigFactory<dyn FeatureExtractor>),
    Retriever(ConfigFactory<dyn Retriever>),
    PairScorer(ConfigFactory<dyn PairScorer>),
    LocalReconstructor(LocalReconstructorFactory),
    Tracker(ConfigFactory<dyn Tracker>),
}

impl BuiltinFactory {
    pub fn kind(&self) -> PluginKind {
        match self {
            Self::FeatureExtractor(_) => PluginKind::FeatureExtractor,
            Self::Retriever(_) => PluginKind::Retriever,
            Self::PairScorer(_) => PluginKind::PairScorer,
            Self::LocalReconstructor(_) => PluginKind::LocalReconstructor,
            Self::Tracker(_) => PluginKind::Tracker,
        }
    }
}

impl fmt::Debug for BuiltinFactory {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "BuiltinFactory({})", self.kind())
    }
}

/// A plugin compiled into this program. The core cannot depend on plugin crates, so the
/// program that links them (the CLI, a test) registers them at start-up.
#[derive(Debug, Clone, Copy)]
pub struct BuiltinPlugin {
    pub name: &'static str,
    pub description: &'static str,
    pub factory: BuiltinFactory,
}

/// A local reconstructor compiled into this program (kept for the plugin crates' registration
/// functions; the same list as [`BuiltinPlugin`]).
#[derive(Debug, Clone, Copy)]
pub struct BuiltinLocalReconstructor {
    pub name: &'static str,
    pub description: &'static str,
    pub create: LocalReconstructorFactory,
}

/// The process-wide list of built-in plugins (registration order).
static BUILTINS: RwLock<Vec<BuiltinPlugin>> = RwLock::new(Vec::new());

/// Registers a built-in plugin for every [`PluginRegistry`] of this process. Registering a
/// (kind, name) again is a no-op (returns false), so start-up code and tests may call a crate's
/// registration function more than once.
pub fn register_builtin(entry: BuiltinPlugin) -> bool {
    let mut list = BUILTINS.write().unwrap_or_else(|e| e.into_inner());
    if list.iter().any(|b| b.name == entry.name && b.factory.kind() == entry.factory.kind()) {
        return false;
    }
    list.push(entry);
    true
}

/// Registers a built-in local reconstructor ([`register_builtin`]).
pub fn register_builtin_local_reconstructor(entry: BuiltinLocalReconstructor) -> bool {
    register_builtin(BuiltinPlugin {
        name: entry.name,
        description: entry.description,
        factory: BuiltinFactory::LocalReconstructor(entry.create),
    })
}

/// The built-in plugins of this build: the robust losses, then the registered plugins in
/// slot order (feature extractor, retriever, pair scorer, local reconstructor, tracker).
pub fn builtin_plugins() -> Vec<PluginInfo> {
    let mut out: Vec<PluginInfo> = ALL_LOSS_KINDS
        .iter()
        .map(|k| PluginInfo {
            kind: PluginKind::RobustLoss,
            name: k.name().to_string(),
            description: format!("built-in {} loss (Ceres semantics)", k.name()),
            path: None,
        })
        .collect();
    let list = BUILTINS.read().unwrap_or_else(|e| e.into_inner());
    for kind in ALL_PLUGIN_KINDS {
        out.extend(list.iter().filter(|b| b.factory.kind() == kind).map(|b| PluginInfo {
            kind,
            name: b.name.to_string(),
            description: b.description.to_string(),
            path: None,
        }));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_losses_by_name() {
        let reg = PluginRegistry::new();
        let l = reg.create_loss("huber", 2.0, &toml::Table::new()).unwrap();
        assert_eq!(l.evaluate(16.0).unwrap()[0], 2.0 * 2.0 * 4.0 - 4.0);
        let Err(err) = reg.create_loss("nope", 1.0, &toml::Table::new()) else { panic!("unknown loss accepted") };
        assert!(err.to_string().contains("huber"), "{err}");
    }

    struct Fixed;
    impl LocalReconstructor for Fixed {
        fn name(&self) -> &str {
            "test-fixed"
        }
        fn reconstruct(
            &self,
            star: &crate::pipeline::stages::Star,
        ) -> Result<crate::pipeline::stages::StarReconstruction, crate::pipeline::stages::StageError> {
            Ok(crate::pipeline::stages::StarReconstruction { star: star.clone(), members: Vec::new() })
        }
    }

    fn create_fixed(args: &LocalReconstructorArgs<'_>) -> Result<Box<dyn LocalReconstructor>, PluginError> {
        if let Some(k) = args.options.keys().next() {
            return Err(PluginError::BadOption(format!("test-fixed: unknown option '{k}'")));
        }
        Ok(Box::new(Fixed))
    }

    #[test]
    fn builtin_local_reconstructor_is_listed_and_created_by_name() {
        let entry = BuiltinLocalReconstructor { name: "test-fixed", description: "test", create: create_fixed };
        register_builtin_local_reconstructor(entry);
        assert!(!register_builtin_local_reconstructor(entry), "second registration of a name is a no-op");
        let reg = PluginRegistry::new();
        let listed = reg.list();
        assert_eq!(
            listed.iter().filter(|i| i.kind == PluginKind::LocalReconstructor && i.name == "test-fixed").count(),
            1
        );
        let table = toml::Table::new();
        let args = LocalReconstructorArgs {
            options: &table,
            base_dir: Path::new("."),
            seed: 0,
            correspondences: None,
            images_dir: None,
        };
        assert_eq!(reg.create_local_reconstructor("test-fixed", &args).unwrap().name(), "test-fixed");
        let Err(err) = reg.create_local_reconstructor("nope", &args) else { panic!("unknown backend accepted") };
        assert!(matches!(err, PluginError::UnknownName { kind: PluginKind::LocalReconstructor, .. }), "{err}");
        assert!(err.to_string().contains("test-fixed"), "{err}");
        let mut bad = toml::Table::new();
        bad.insert("colour".into(), toml::Value::String("blue".into()));
        let args = LocalReconstructorArgs { options: &bad, ..args };
        assert!(reg.create_local_reconstructor("test-fixed", &args).is_err());
    }

    #[test]
    fn missing_file_and_non_plugin_library() {
        let err = load_plugin(Path::new("/nonexistent/libx.so")).unwrap_err();
        assert!(matches!(err, PluginError::NotFound(_)));
        let err = load_plugin(Path::new("/tmp")).unwrap_err();
        assert!(matches!(err, PluginError::Load { .. }), "{err}");
    }
}
