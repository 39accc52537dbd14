//! `python` pair scorer: the Python bridge's pair-scorer plugin (C ABI v5, kind 4). It embeds a
//! Python interpreter (`gluemap_python_embed`) and asks a pair-scorer adapter of
//! `gluemap_adapters` (python/adapters: `dgpp`, `standin-dgpp`) for one score in [0, 1] per
//! verified pair. Built as a `cdylib` and loaded only when a config names it:
//!
//! ```toml
//! [plugins]
//! load = ["target/release/libgluemap_python_pair_scorer.so"]
//! [pair_scoring]
//! scorer = "python"
//! [pair_scoring.options]
//! adapter = "dgpp"
//! weights = "/models/dgpp/checkpoint-dg+visym.pth"
//! source = "/src/doppelgangers-plusplus"
//! python_executable = ".venv/bin/python"
//! ```
//!
//! The adapter's `score(pairs)` gets one dict per pair (`image_id1`, `image_id2`, `name1`,
//! `name2`, `path1`, `path2` below the host's `images_dir`, `num_matches`, `num_inliers`,
//! `has_pose`, `rotation_wxyz`, `translation`) and returns the scores; the host checks their
//! count and range. A Python exception becomes the stage's error with its traceback.

use std::path::PathBuf;

use gluemap_core::plugin::abi::{PairEvidenceView, PairScorerPlugin, PluginState};
use gluemap_python_embed::{describe, images_dir, Adapter};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

pub struct PythonPairScorer {
    adapter: Adapter,
    /// The run's image folder (the host adds `images_dir`); images are `<images_dir>/<name>`.
    images_dir: PathBuf,
}

impl PluginState for PythonPairScorer {
    fn create(config: &toml::Table) -> Result<Self, String> {
        Ok(Self {
            adapter: Adapter::create(config, "create_pair_scorer", "dgpp", "pair_scoring")?,
            images_dir: images_dir(config),
        })
    }
}

impl PairScorerPlugin for PythonPairScorer {
    fn score(&self, evidence: &[PairEvidenceView]) -> Result<Vec<f64>, String> {
        let path = |name: &str| {
            if name.is_empty() || self.images_dir.as_os_str().is_empty() {
                String::new()
            } else {
                self.images_dir.join(name).to_string_lossy().into_owned()
            }
        };
        Python::attach(|py| -> PyResult<Vec<f64>> {
            let list = PyList::empty(py);
            for e in evidence {
                let (n1, n2) = e.names();
                let d = PyDict::new(py);
                d.set_item("image_id1", e.image_id1)?;
                d.set_item("image_id2", e.image_id2)?;
                d.set_item("name1", n1)?;
                d.set_item("name2", n2)?;
                d.set_item("path1", path(n1))?;
                d.set_item("path2", path(n2))?;
                d.set_item("num_matches", e.num_matches)?;
                d.set_item("num_inliers", e.num_inliers)?;
                d.set_item("has_pose", e.has_pose != 0)?;
                d.set_item("rotation_wxyz", e.rotation_wxyz.to_vec())?;
                d.set_item("translation", e.translation.to_vec())?;
                list.append(d)?;
            }
            self.adapter.object.bind(py).call_method1("score", (list,))?.extract()
        })
        .map_err(|e| Python::attach(|py| format!("python pair scorer {}: {}", self.adapter.name, describe(py, &e))))
    }
}

gluemap_core::export_pair_scorer_plugin!(
    PythonPairScorer,
    c"python",
    c"Python bridge pair scorer: a gluemap_adapters pair scorer (dgpp, and the stand-in standin-dgpp) in an embedded interpreter"
);
