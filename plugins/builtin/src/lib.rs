//! The built-in plugins, registered in one place. The core and the pipeline cannot depend on
//! the plugin crates (they define the slots the plugins fill), so each front end — the
//! `gluemap` CLI and the Python package — calls [`register_builtin_plugins`] once at start.

/// Registers every built-in plugin with the global registry (idempotent).
pub fn register_builtin_plugins() {
    gluemap_sift::register_builtin();
    gluemap_retrieval::register_builtin();
    gluemap_pair_scorer::register_builtin();
    gluemap_classical::register();
    gluemap_synthetic::register_builtin();
}
