//! The built-in plugin entry: `[local] backend = "classical"` with `[local.options]` (see
//! [`crate::options`]). `seed` defaults to the run's seed.

use gluemap_core::pipeline::stages::LocalReconstructor;
use gluemap_core::plugin::{
    register_builtin_local_reconstructor, BuiltinLocalReconstructor, LocalReconstructorArgs, PluginError,
};

use crate::{ClassicalOptions, ClassicalReconstructor};

/// The backend's name in configs.
pub const NAME: &str = "classical";

/// Registers `classical` as a built-in local reconstructor (idempotent: returns false if it
/// was registered already).
pub fn register() -> bool {
    register_builtin_local_reconstructor(BuiltinLocalReconstructor {
        name: NAME,
        description: "classical star reconstruction from the verified two-view geometries: P3P registration, triangulation, local BA (CPU)",
        create,
    })
}

/// The factory: options from `[local.options]`, the front end's verified matches required.
pub fn create(args: &LocalReconstructorArgs<'_>) -> Result<Box<dyn LocalReconstructor>, PluginError> {
    let mut options = ClassicalOptions::from_toml(args.options).map_err(PluginError::BadOption)?;
    if !args.options.contains_key("seed") {
        options.seed = args.seed;
    }
    let Some(graph) = args.correspondences else {
        return Err(PluginError::Create {
            name: NAME.into(),
            message: "the classical backend needs the front end's verified matches (no correspondence graph was given)"
                .into(),
        });
    };
    Ok(Box::new(ClassicalReconstructor::new(graph.clone(), options)))
}

#[cfg(test)]
mod tests {
    use std::path::Path;
    use std::sync::Arc;

    use gluemap_core::plugin::PluginRegistry;
    use gluemap_core::scene::CorrespondenceGraph;

    use super::*;

    fn args<'a>(options: &'a toml::Table, graph: Option<&'a Arc<CorrespondenceGraph>>) -> LocalReconstructorArgs<'a> {
        LocalReconstructorArgs { options, base_dir: Path::new("."), seed: 3, correspondences: graph, images_dir: None }
    }

    #[test]
    fn factory_needs_the_correspondences() {
        let t = toml::Table::new();
        let Err(e) = create(&args(&t, None)) else { panic!("created without correspondences") };
        assert!(matches!(e, PluginError::Create { .. }), "{e:?}");
        assert!(e.to_string().contains("verified matches"), "{e}");
    }

    #[test]
    fn factory_refuses_bad_options() {
        let graph = Arc::new(CorrespondenceGraph::default());
        let t: toml::Table = toml::from_str("min_inlier = 5").unwrap();
        let Err(e) = create(&args(&t, Some(&graph))) else { panic!("accepted an unknown key") };
        assert!(matches!(e, PluginError::BadOption(_)) && e.to_string().contains("min_inlier"), "{e:?}");
    }

    #[test]
    fn registered_backend_is_created_by_name() {
        register();
        assert!(!register(), "a second registration is a no-op");
        let graph = Arc::new(CorrespondenceGraph::default());
        let t = toml::Table::new();
        let r = PluginRegistry::new().create_local_reconstructor(NAME, &args(&t, Some(&graph))).unwrap();
        assert_eq!(r.name(), NAME);
        // Its stars are the pairs' relative poses at the graph's cameras: the pipeline's second
        // pass rebuilds them when the refinement corrects a focal length.
        assert!(r.uses_graph_intrinsics());
    }
}
