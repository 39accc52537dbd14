//! `python` retriever: the Python bridge's retriever plugin (C ABI v5, kind 3). It embeds a
//! Python interpreter (`gluemap_python_embed`) and asks a retriever adapter of
//! `gluemap_adapters` (python/adapters: `salad`, `standin-salad`) for the candidate pairs.
//! Built as a `cdylib` and loaded only when a config names it:
//!
//! ```toml
//! [plugins]
//! load = ["target/release/libgluemap_python_retriever.so"]
//! [retrieval]
//! retriever = "python"
//! [retrieval.options]
//! adapter = "salad"
//! weights = "/models/salad/dino_salad.ckpt"
//! source = "/src/salad"                    # a checkout of github.com/serizba/salad
//! python_executable = ".venv/bin/python"
//! num_neighbors = 100
//! ```
//!
//! The adapter's `candidate_pairs(images)` gets one dict per image (`image_id`, `name`, `path`
//! below the host's `images_dir`) and returns `(id1, id2)` pairs; the host checks them (known,
//! distinct ids). A Python exception becomes the stage's error with its traceback.

use std::path::PathBuf;

use gluemap_core::plugin::abi::{PluginState, RetrievalImage, RetrieverPlugin};
use gluemap_python_embed::{describe, images_dir, Adapter};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

pub struct PythonRetriever {
    adapter: Adapter,
    /// The run's image folder (the host adds `images_dir`); images are `<images_dir>/<name>`.
    images_dir: PathBuf,
}

impl PluginState for PythonRetriever {
    fn create(config: &toml::Table) -> Result<Self, String> {
        Ok(Self {
            adapter: Adapter::create(config, "create_retriever", "salad", "retrieval")?,
            images_dir: images_dir(config),
        })
    }
}

impl RetrieverPlugin for PythonRetriever {
    fn candidate_pairs(&self, images: &[RetrievalImage<'_>]) -> Result<Vec<(u32, u32)>, String> {
        Python::attach(|py| -> PyResult<Vec<(u32, u32)>> {
            let list = PyList::empty(py);
            for im in images {
                let d = PyDict::new(py);
                d.set_item("image_id", im.image_id)?;
                d.set_item("name", im.name)?;
                d.set_item("path", self.images_dir.join(im.name).to_string_lossy().as_ref())?;
                list.append(d)?;
            }
            self.adapter.object.bind(py).call_method1("candidate_pairs", (list,))?.extract()
        })
        .map_err(|e| Python::attach(|py| format!("python retriever {}: {}", self.adapter.name, describe(py, &e))))
    }
}

gluemap_core::export_retriever_plugin!(
    PythonRetriever,
    c"python",
    c"Python bridge retriever: a gluemap_adapters retriever (salad, and the stand-in standin-salad) in an embedded interpreter"
);
