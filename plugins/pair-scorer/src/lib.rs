//! Geometric pair scorer (slot `gluemap_core::pipeline::stages::PairScorer`): a score in [0, 1]
//! from the inlier count and inlier ratio of a verified pair, the CPU stand-in for Doppelgangers++.
//!
//! # Formula
//!
//! With `n` verified inliers out of `m` putative matches,
//!
//! ```text
//! s = (1 − exp(−n / τ)) · min(1, (n / m) / ρ0)      if n ≥ n_min and m > 0,   else 0.
//! ```
//!
//! * The count term saturates: a pair with a few hundred inliers is certain, one with `τ` inliers
//!   scores `1 − 1/e ≈ 0.63`. Defaults `τ = 15`, `n_min = 15` (COLMAP's
//!   `TwoViewGeometryOptions::min_num_inliers`): 15 inliers → 0.63, 25 → 0.81, 30 → 0.86,
//!   50 → 0.96. (τ = 50 put only pairs with ≳ 80 inliers above the view graph's initial 0.8:
//!   on templeSparseRing 20 of 35 verified pairs, stars of 3.5 images, and motion averaging
//!   from too few edges.)
//! * The ratio term penalises pairs whose inliers are a small fraction of the matches: repeated
//!   structures and symmetric scenes (doppelgangers) produce many putative matches of which only
//!   a small, accidentally consistent subset survives verification. Default `ρ0 = 0.25`: pairs
//!   with a quarter or more of their matches verified are not penalised.
//!
//! # Why this shape
//!
//! The score feeds the dynamic thresholding of the view graph (paper §3.1): edges above an
//! initial threshold (0.8 in `[pair_scoring]`) form the graph, and the threshold is lowered step
//! by step only where needed to keep it connected. The score must therefore *rank* edges
//! (monotone in both inliers and ratio), be bounded in [0, 1], and put well-supported pairs
//! (≥ ~100 inliers at a healthy ratio) above the initial threshold while weak or suspicious pairs
//! only enter when the graph would otherwise fall apart. The product form makes both conditions
//! necessary: many inliers cannot compensate an implausibly low inlier ratio and vice versa.

use gluemap_core::pipeline::stages::{PairEvidence, PairScorer, StageError};

/// Parameters of [`GeometricPairScorer`] (see the crate documentation for the formula).
#[derive(Debug, Clone, PartialEq)]
pub struct GeometricPairScorerOptions {
    /// Inlier count scale `τ` of the saturating count term.
    pub inlier_scale: f64,
    /// Inlier ratio `ρ0` at and above which the ratio term is 1.
    pub full_inlier_ratio: f64,
    /// Pairs with fewer inliers score 0 (COLMAP's `min_num_inliers`).
    pub min_num_inliers: usize,
}

impl Default for GeometricPairScorerOptions {
    fn default() -> Self {
        Self { inlier_scale: 15.0, full_inlier_ratio: 0.25, min_num_inliers: 15 }
    }
}

/// Why options are unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScorerOptionsError {
    #[error("inlier_scale must be positive and finite, got {0}")]
    InlierScale(f64),
    #[error("full_inlier_ratio must be in (0, 1], got {0}")]
    FullInlierRatio(f64),
}

/// The default pair scorer: a geometric score from the verified two-view relation.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GeometricPairScorer {
    options: GeometricPairScorerOptions,
}

impl GeometricPairScorer {
    pub fn new(options: GeometricPairScorerOptions) -> Result<Self, ScorerOptionsError> {
        if !(options.inlier_scale.is_finite() && options.inlier_scale > 0.0) {
            return Err(ScorerOptionsError::InlierScale(options.inlier_scale));
        }
        if !(options.full_inlier_ratio > 0.0 && options.full_inlier_ratio <= 1.0) {
            return Err(ScorerOptionsError::FullInlierRatio(options.full_inlier_ratio));
        }
        Ok(Self { options })
    }

    pub fn options(&self) -> &GeometricPairScorerOptions {
        &self.options
    }

    /// The score of `num_inliers` verified out of `num_matches` putative matches.
    pub fn score_counts(&self, num_inliers: usize, num_matches: usize) -> f64 {
        let o = &self.options;
        if num_matches == 0 || num_inliers < o.min_num_inliers.max(1) {
            return 0.0;
        }
        let n = num_inliers as f64;
        let ratio = (n / num_matches as f64).min(1.0);
        (1.0 - (-n / o.inlier_scale).exp()) * (ratio / o.full_inlier_ratio).min(1.0)
    }
}

impl PairScorer for GeometricPairScorer {
    fn name(&self) -> &str {
        "geometric"
    }

    fn score(&self, evidence: &[PairEvidence]) -> Result<Vec<f64>, StageError> {
        evidence
            .iter()
            .map(|e| {
                if e.num_inliers > e.num_matches {
                    return Err(StageError::Failed {
                        stage: "pair scoring",
                        message: format!(
                            "pair ({}, {}): {} inliers exceed {} matches",
                            e.pair.first, e.pair.second, e.num_inliers, e.num_matches
                        ),
                    });
                }
                Ok(self.score_counts(e.num_inliers, e.num_matches))
            })
            .collect()
    }
}

/// Registers `geometric` as the built-in pair scorer (idempotent); `min_num_inliers` comes
/// from `[matching] min_num_inliers`.
pub fn register_builtin() {
    gluemap_core::plugin::register_builtin(gluemap_core::plugin::BuiltinPlugin {
        name: "geometric",
        description: "geometric score from verified inlier count and ratio (CPU stand-in for Doppelgangers++)",
        factory: gluemap_core::plugin::BuiltinFactory::PairScorer(create_from_config),
    });
}

fn create_from_config(
    cfg: &gluemap_core::pipeline::config::PipelineConfig,
) -> Result<Box<dyn PairScorer>, gluemap_core::plugin::PluginError> {
    let options = GeometricPairScorerOptions {
        min_num_inliers: cfg.matching.min_num_inliers as usize,
        ..GeometricPairScorerOptions::default()
    };
    GeometricPairScorer::new(options)
        .map(|s| Box::new(s) as Box<dyn PairScorer>)
        .map_err(|e| gluemap_core::plugin::PluginError::Create { name: "geometric".into(), message: e.to_string() })
}

#[cfg(test)]
mod tests {
    use gluemap_core::pipeline::stages::ImagePair;

    use super::*;

    fn evidence(num_inliers: usize, num_matches: usize) -> PairEvidence {
        PairEvidence {
            pair: ImagePair::new(1, 2),
            num_matches,
            num_inliers,
            cam2_from_cam1: None,
            fundamental: None,
            names: Default::default(),
        }
    }

    #[test]
    fn bounded_and_monotone_in_inliers_and_ratio() {
        let s = GeometricPairScorer::default();
        let mut previous = 0.0;
        for n in 0..2000 {
            let v = s.score_counts(n, 2000);
            assert!((0.0..=1.0).contains(&v), "score {v} out of bounds");
            assert!(v >= previous, "not monotone in inliers at {n}");
            previous = v;
        }
        assert!(previous > 0.99);
        // Fewer matches for the same inliers = higher ratio = not lower score.
        let mut previous = 0.0;
        for m in (100..5000).rev() {
            let v = s.score_counts(100, m);
            assert!(v >= previous, "not monotone in ratio at {m} matches");
            previous = v;
        }
    }

    #[test]
    fn documented_values() {
        let s = GeometricPairScorer::default();
        // τ = 15: 30 inliers at a healthy ratio → 1 − e⁻² ≈ 0.865.
        assert!((s.score_counts(30, 60) - (1.0 - (-2.0f64).exp())).abs() < 1e-12);
        assert!(s.score_counts(30, 60) > 0.8, "well-supported pairs pass the initial threshold");
        assert!(s.score_counts(20, 40) < 0.8, "weak pairs enter only to connect the graph");
        // Inlier ratio 5 %: penalised by a factor 0.2.
        assert!((s.score_counts(30, 600) - 0.2 * (1.0 - (-2.0f64).exp())).abs() < 1e-12);
    }

    #[test]
    fn degenerate_cases_score_zero_or_fail() {
        let s = GeometricPairScorer::default();
        assert_eq!(s.score_counts(0, 0), 0.0);
        assert_eq!(s.score_counts(14, 20), 0.0, "below COLMAP's min_num_inliers");
        assert!(s.score_counts(15, 20) > 0.0);
        let scores = s.score(&[evidence(0, 100), evidence(300, 300)]).unwrap();
        assert_eq!(scores[0], 0.0);
        assert!(scores[1] > 0.99);
        assert!(s.score(&[evidence(10, 5)]).is_err(), "more inliers than matches is inconsistent");
    }

    #[test]
    fn options_are_validated() {
        let bad = GeometricPairScorerOptions { inlier_scale: 0.0, ..Default::default() };
        assert_eq!(GeometricPairScorer::new(bad), Err(ScorerOptionsError::InlierScale(0.0)));
        let bad = GeometricPairScorerOptions { full_inlier_ratio: 1.5, ..Default::default() };
        assert_eq!(GeometricPairScorer::new(bad), Err(ScorerOptionsError::FullInlierRatio(1.5)));
    }
}
