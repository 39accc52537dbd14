//! An external gluemap plugin: a pair scorer (the Doppelganger-filter slot) that scores a
//! verified pair by its inlier ratio `num_inliers / num_matches`, and 0 below `min_inliers`
//! inliers (config `{ min_inliers = 15 }`, an integer ≥ 0). Built as a `cdylib`.
//!
//! The worked example of a pair scorer behind the plugin ABI (docs/plugins.md): plain Rust behind
//! [`gluemap_core::plugin::abi::PairScorerPlugin`], made a C ABI by `export_pair_scorer_plugin!`.

use gluemap_core::plugin::abi::{PairEvidenceView, PairScorerPlugin, PluginState};
use gluemap_core::plugin::HOST_OPTION_KEYS;

#[derive(Debug)]
pub struct InlierRatioScorer {
    min_inliers: u64,
}

impl PluginState for InlierRatioScorer {
    fn create(config: &toml::Table) -> Result<Self, String> {
        if let Some(key) = config.keys().find(|k| *k != "min_inliers" && !HOST_OPTION_KEYS.contains(&k.as_str())) {
            return Err(format!("unknown option '{key}' (inlier_ratio takes only 'min_inliers')"));
        }
        let min_inliers = match config.get("min_inliers") {
            None => 15,
            Some(toml::Value::Integer(v)) if *v >= 0 => *v as u64,
            Some(other) => return Err(format!("'min_inliers' must be an integer ≥ 0, got {other}")),
        };
        Ok(Self { min_inliers })
    }
}

impl PairScorerPlugin for InlierRatioScorer {
    fn score(&self, evidence: &[PairEvidenceView]) -> Result<Vec<f64>, String> {
        Ok(evidence
            .iter()
            .map(|e| {
                if e.num_inliers < self.min_inliers || e.num_matches == 0 {
                    0.0
                } else {
                    (e.num_inliers as f64 / e.num_matches as f64).min(1.0)
                }
            })
            .collect())
    }
}

gluemap_core::export_pair_scorer_plugin!(
    InlierRatioScorer,
    c"inlier_ratio",
    c"verified inlier ratio, 0 below min_inliers (example external plugin)"
);
