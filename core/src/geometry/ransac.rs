//! LO-RANSAC, exactly as COLMAP's `LORANSAC<Estimator, LocalEstimator>` (`colmap/optim/loransac.h`)
//! with `RandomSampler` and `InlierSupportMeasurer` or `MEstimatorSupportMeasurer`.
//!
//! * **Sampling**: uniform, without replacement: a partial Fisher–Yates shuffle of the index
//!   list (COLMAP's `RandomSampler::Sample` → `Shuffle(num_samples, &sample_idxs_)`), seeded
//!   ([`RansacOptions::random_seed`], ChaCha8).
//! * **Support**: the number of inliers (`r_i ≤ max_error²`, residuals are squared), ties broken
//!   by the smaller sum of inlier residuals (`InlierSupportMeasurer::IsLeftBetter`), or the MSAC
//!   cost `Σ min(r_i, max_error²)` (`MEstimatorSupportMeasurer`), see [`SupportMeasure`].
//! * **Local optimization**: whenever a minimal-sample model becomes the best one and has more
//!   than `kMinNumSamples` inliers, the local estimator is run on its inliers
//!   ([`Estimator::estimate_local`]: a non-minimal fit, or a refinement of the current best model
//!   as COLMAP does for a local estimator with `Refine`); this repeats (at most 10 times) while
//!   the best inlier count grows.
//! * **Trial count**: `ComputeNumTrials(n_inl, N, p, m) = ⌈log(1 − p) / log(1 − (n_inl/N)^k) · m⌉`
//!   with `k = kMinNumSamples`; the upper bound is
//!   `min(max_num_trials, ComputeNumTrials(min_inlier_ratio · N))` and the loop stops as soon as
//!   `trials ≥ dyn_max_num_trials` and `trials ≥ min_num_trials`.
//!
//! One departure that changes no result: a sample model's residuals are computed in blocks and
//! the model is abandoned once it cannot reach the best inlier count (see `RESIDUAL_BLOCK`).
//!
//! The inner loop allocates nothing after the first few trials: sample, residual, inlier and
//! model buffers live in the [`Ransac`] object and are reused.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A model estimator for RANSAC: a minimal (or non-minimal) solver plus its residual.
///
/// Residuals are **squared** errors (compared with `max_error²`), as in COLMAP.
pub trait Estimator {
    type X: Copy;
    type Y: Copy;
    type Model: Clone;
    /// COLMAP's `kMinNumSamples`.
    const MIN_NUM_SAMPLES: usize;
    /// Appends every model consistent with the samples to `models` (cleared by the caller).
    fn estimate(&self, x: &[Self::X], y: &[Self::Y], models: &mut Vec<Self::Model>);
    /// Writes the squared residual of every correspondence into `residuals` (same length as `x`).
    fn residuals(&self, x: &[Self::X], y: &[Self::Y], model: &Self::Model, residuals: &mut [f64]);
    /// The local-optimization step of LO-RANSAC on the current inliers, given the current best
    /// model. Default: a fresh non-minimal fit ([`Estimator::estimate`]). COLMAP's `loransac.h`
    /// instead calls `LocalEstimator::Refine(X, Y, &model)` on a copy of the best model when the
    /// local estimator has one (e.g. `FundamentalMatrixSampsonEstimator`); such estimators
    /// override this and push the refined model (nothing if the refinement fails).
    fn estimate_local(&self, x: &[Self::X], y: &[Self::Y], initial: &Self::Model, models: &mut Vec<Self::Model>) {
        let _ = initial;
        self.estimate(x, y, models);
    }
}

/// How RANSAC ranks models (COLMAP's `SupportMeasurer` template argument).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SupportMeasure {
    /// `InlierSupportMeasurer`: more inliers wins, ties broken by the smaller inlier residual sum.
    #[default]
    InlierCount,
    /// `MEstimatorSupportMeasurer` (MSAC, Torr & Zisserman 2000): the smaller truncated cost
    /// `Σᵢ min(rᵢ, max_error²)` wins. COLMAP 4.2 ranks its F and H hypotheses this way; it
    /// prefers the more accurate of two models with similar inlier counts.
    MEstimator,
}

/// COLMAP's `RANSACOptions`. [`Default`] is the value nested in pycolmap 4.2.1's
/// `TwoViewGeometryOptions().ransac` (a bare `RANSACOptions()` has other values).
#[derive(Debug, Clone, PartialEq)]
pub struct RansacOptions {
    /// Maximum residual (not squared) of an inlier, in the unit of the estimator's data.
    pub max_error: f64,
    pub min_inlier_ratio: f64,
    pub confidence: f64,
    pub dyn_num_trials_multiplier: f64,
    pub min_num_trials: usize,
    pub max_num_trials: usize,
    /// Seed of the sampler (COLMAP's `random_seed`; `-1` there means "random", we always seed).
    pub random_seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self {
            max_error: 4.0,
            min_inlier_ratio: 0.25,
            confidence: 0.999,
            dyn_num_trials_multiplier: 3.0,
            min_num_trials: 100,
            max_num_trials: 10000,
            random_seed: 0,
        }
    }
}

impl RansacOptions {
    /// COLMAP's `RANSACOptions::Check`.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.max_error > 0.0 && self.max_error.is_finite()) {
            return Err(format!("ransac max_error must be > 0, got {}", self.max_error));
        }
        if !(0.0..=1.0).contains(&self.min_inlier_ratio) {
            return Err(format!("ransac min_inlier_ratio must be in [0, 1], got {}", self.min_inlier_ratio));
        }
        if !(0.0..=1.0).contains(&self.confidence) {
            return Err(format!("ransac confidence must be in [0, 1], got {}", self.confidence));
        }
        if self.dyn_num_trials_multiplier.is_nan() || self.dyn_num_trials_multiplier <= 0.0 {
            return Err(format!(
                "ransac dyn_num_trials_multiplier must be > 0, got {}",
                self.dyn_num_trials_multiplier
            ));
        }
        if self.min_num_trials > self.max_num_trials {
            return Err(format!(
                "ransac min_num_trials ({}) exceeds max_num_trials ({})",
                self.min_num_trials, self.max_num_trials
            ));
        }
        Ok(())
    }
}

/// COLMAP's `InlierSupportMeasurer::Support` and `MEstimatorSupportMeasurer::Support` in one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Support {
    pub num_inliers: usize,
    /// Sum of the (squared) residuals of the inliers.
    pub residual_sum: f64,
    /// MSAC cost `Σᵢ min(rᵢ, max_residual)` over all correspondences.
    pub score: f64,
}

impl Default for Support {
    fn default() -> Self {
        Self { num_inliers: 0, residual_sum: f64::MAX, score: f64::MAX }
    }
}

impl Support {
    /// An empty accumulator (no correspondence seen yet).
    pub fn zero() -> Self {
        Self { num_inliers: 0, residual_sum: 0.0, score: 0.0 }
    }

    /// `InlierSupportMeasurer::Evaluate` and `MEstimatorSupportMeasurer::Evaluate`.
    pub fn evaluate(residuals: &[f64], max_residual: f64) -> Self {
        let mut s = Support::zero();
        s.accumulate(residuals, max_residual);
        s
    }

    /// Adds the residuals of more correspondences.
    fn accumulate(&mut self, residuals: &[f64], max_residual: f64) {
        for &r in residuals {
            if r <= max_residual {
                self.num_inliers += 1;
                self.residual_sum += r;
                self.score += r;
            } else {
                self.score += max_residual;
            }
        }
    }

    /// `IsLeftBetter` of the chosen measurer.
    pub fn is_better_by(&self, other: &Support, measure: SupportMeasure) -> bool {
        match measure {
            SupportMeasure::InlierCount => self.is_better_than(other),
            SupportMeasure::MEstimator => self.score < other.score,
        }
    }

    /// `InlierSupportMeasurer::IsLeftBetter`: more inliers, or as many with a smaller residual sum.
    pub fn is_better_than(&self, other: &Support) -> bool {
        self.num_inliers > other.num_inliers
            || (self.num_inliers == other.num_inliers && self.residual_sum < other.residual_sum)
    }
}

/// COLMAP's `RANSAC::Report`.
#[derive(Debug, Clone)]
pub struct RansacReport<M> {
    pub success: bool,
    pub num_trials: usize,
    pub support: Support,
    /// `inlier_mask[i]` ⇔ correspondence `i` is an inlier of `model`.
    pub inlier_mask: Vec<bool>,
    /// The best model (`None` when no model was found).
    pub model: Option<M>,
}

impl<M> RansacReport<M> {
    fn failure(num_trials: usize) -> Self {
        Self { success: false, num_trials, support: Support::default(), inlier_mask: Vec::new(), model: None }
    }
}

/// COLMAP's `RANSAC::ComputeNumTrials`:
/// `⌈log(1 − confidence) / log(1 − (num_inliers / num_samples)^k) · multiplier⌉`.
pub fn compute_num_trials(
    num_inliers: usize,
    num_samples: usize,
    min_num_samples: usize,
    confidence: f64,
    multiplier: f64,
) -> usize {
    let inlier_ratio = num_inliers as f64 / num_samples as f64;
    let nom = 1.0 - confidence;
    if nom <= 0.0 {
        return usize::MAX;
    }
    let denom = 1.0 - inlier_ratio.powi(min_num_samples as i32);
    if denom <= 0.0 {
        return 1;
    }
    if denom == 1.0 {
        return usize::MAX;
    }
    let n = (nom.ln() / denom.ln() * multiplier).ceil();
    if n >= usize::MAX as f64 {
        usize::MAX
    } else {
        n as usize
    }
}

/// Correspondences per residual block of the early-termination test.
const RESIDUAL_BLOCK: usize = 128;

/// LO-RANSAC with a minimal estimator `E` and a local (non-minimal) estimator `L` on the same data.
pub struct Ransac<E: Estimator, L: Estimator<X = E::X, Y = E::Y, Model = E::Model>> {
    pub options: RansacOptions,
    /// How hypotheses are ranked ([`SupportMeasure::InlierCount`] unless set).
    pub support_measure: SupportMeasure,
    pub estimator: E,
    pub local_estimator: L,
    // Reused buffers.
    sample_idxs: Vec<usize>,
    x_sample: Vec<E::X>,
    y_sample: Vec<E::Y>,
    x_inlier: Vec<E::X>,
    y_inlier: Vec<E::Y>,
    residuals: Vec<f64>,
    models: Vec<E::Model>,
    local_models: Vec<E::Model>,
}

impl<E: Estimator, L: Estimator<X = E::X, Y = E::Y, Model = E::Model>> Ransac<E, L> {
    pub fn new(options: RansacOptions, estimator: E, local_estimator: L) -> Self {
        Self {
            options,
            support_measure: SupportMeasure::InlierCount,
            estimator,
            local_estimator,
            sample_idxs: Vec::new(),
            x_sample: Vec::new(),
            y_sample: Vec::new(),
            x_inlier: Vec::new(),
            y_inlier: Vec::new(),
            residuals: Vec::new(),
            models: Vec::new(),
            local_models: Vec::new(),
        }
    }

    /// Ranks hypotheses by `measure` (COLMAP's `SupportMeasurer` template argument).
    pub fn with_support_measure(mut self, measure: SupportMeasure) -> Self {
        self.support_measure = measure;
        self
    }

    /// COLMAP's `LORANSAC::Estimate`. `x` and `y` must have the same length.
    pub fn estimate(&mut self, x: &[E::X], y: &[E::Y]) -> RansacReport<E::Model> {
        assert_eq!(x.len(), y.len(), "RANSAC needs as many X as Y");
        let n = x.len();
        let k = E::MIN_NUM_SAMPLES;
        if n < k {
            return RansacReport::failure(0);
        }
        let opts = &self.options;
        let max_residual = opts.max_error * opts.max_error;
        let mut rng = ChaCha8Rng::seed_from_u64(opts.random_seed);

        self.sample_idxs.clear();
        self.sample_idxs.extend(0..n);
        self.residuals.clear();
        self.residuals.resize(n, 0.0);

        let max_num_trials = opts.max_num_trials.min(compute_num_trials(
            (opts.min_inlier_ratio * n as f64) as usize,
            n,
            k,
            opts.confidence,
            opts.dyn_num_trials_multiplier,
        ));
        let mut dyn_max_num_trials = max_num_trials;
        let min_num_trials = opts.min_num_trials;

        let mut best_support = Support::default();
        let mut best_model: Option<E::Model> = None;
        let mut best_model_is_local = false;
        let mut num_trials = 0;

        while num_trials < max_num_trials {
            num_trials += 1;
            // Partial Fisher–Yates shuffle of the first k indices.
            for i in 0..k {
                let j = rng.random_range(i..n);
                self.sample_idxs.swap(i, j);
            }
            self.x_sample.clear();
            self.y_sample.clear();
            for &i in &self.sample_idxs[..k] {
                self.x_sample.push(x[i]);
                self.y_sample.push(y[i]);
            }
            self.models.clear();
            self.estimator.estimate(&self.x_sample, &self.y_sample, &mut self.models);

            for mi in 0..self.models.len() {
                // Residuals in blocks, abandoning a model as soon as it cannot beat the best one
                // whatever the remaining residuals are (inlier count: even if all of them were
                // inliers; MSAC: the cost only grows). This changes no decision.
                let measure = self.support_measure;
                let mut support = Support::zero();
                let mut hopeless = false;
                let mut start = 0;
                while start < n {
                    let end = (start + RESIDUAL_BLOCK).min(n);
                    let block = &mut self.residuals[start..end];
                    self.estimator.residuals(&x[start..end], &y[start..end], &self.models[mi], block);
                    support.accumulate(block, max_residual);
                    let cannot_win = match measure {
                        SupportMeasure::InlierCount => support.num_inliers + (n - end) < best_support.num_inliers,
                        SupportMeasure::MEstimator => support.score >= best_support.score,
                    };
                    if cannot_win {
                        hopeless = true;
                        break;
                    }
                    start = end;
                }
                if hopeless || !support.is_better_by(&best_support, measure) {
                    continue;
                }
                best_support = support;
                best_model = Some(self.models[mi].clone());
                best_model_is_local = false;

                if support.num_inliers > k && support.num_inliers >= L::MIN_NUM_SAMPLES {
                    // Local optimization on the inliers, repeated while the inlier set grows.
                    for _ in 0..10 {
                        self.x_inlier.clear();
                        self.y_inlier.clear();
                        for i in 0..n {
                            if self.residuals[i] <= max_residual {
                                self.x_inlier.push(x[i]);
                                self.y_inlier.push(y[i]);
                            }
                        }
                        self.local_models.clear();
                        let Some(initial) = best_model.as_ref() else { break };
                        self.local_estimator.estimate_local(
                            &self.x_inlier,
                            &self.y_inlier,
                            initial,
                            &mut self.local_models,
                        );
                        let prev_best_num_inliers = best_support.num_inliers;
                        for lm in &self.local_models {
                            self.local_estimator.residuals(x, y, lm, &mut self.residuals);
                            let local_support = Support::evaluate(&self.residuals, max_residual);
                            if local_support.is_better_by(&best_support, measure) {
                                best_support = local_support;
                                best_model = Some(lm.clone());
                                best_model_is_local = true;
                            }
                        }
                        if best_support.num_inliers <= prev_best_num_inliers {
                            break;
                        }
                        if let Some(m) = &best_model {
                            self.local_estimator.residuals(x, y, m, &mut self.residuals);
                        }
                    }
                }
                dyn_max_num_trials = compute_num_trials(
                    best_support.num_inliers,
                    n,
                    k,
                    self.options.confidence,
                    self.options.dyn_num_trials_multiplier,
                );
            }
            if dyn_max_num_trials <= num_trials && num_trials >= min_num_trials {
                break;
            }
        }

        let Some(model) = best_model else {
            return RansacReport::failure(num_trials);
        };
        if best_support.num_inliers < k {
            return RansacReport { model: Some(model), ..RansacReport::failure(num_trials) };
        }
        if best_model_is_local {
            self.local_estimator.residuals(x, y, &model, &mut self.residuals);
        } else {
            self.estimator.residuals(x, y, &model, &mut self.residuals);
        }
        let inlier_mask = self.residuals.iter().map(|&r| r <= max_residual).collect();
        RansacReport { success: true, num_trials, support: best_support, inlier_mask, model: Some(model) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn num_trials_matches_formula() {
        // 50% inliers, 8 samples, p = 0.999, m = 3: ceil(log(0.001)/log(1 - 1/256) * 3).
        let expected = ((0.001f64).ln() / (1.0 - 0.5f64.powi(8)).ln() * 3.0).ceil() as usize;
        assert_eq!(compute_num_trials(50, 100, 8, 0.999, 3.0), expected);
        assert_eq!(compute_num_trials(100, 100, 8, 0.999, 3.0), 1);
        assert_eq!(compute_num_trials(0, 100, 8, 0.999, 3.0), usize::MAX);
        assert_eq!(compute_num_trials(10, 100, 8, 1.0, 3.0), usize::MAX);
    }

    #[test]
    fn support_tie_break_on_residual_sum() {
        let a = Support { num_inliers: 5, residual_sum: 1.0, score: 0.0 };
        let b = Support { num_inliers: 5, residual_sum: 2.0, score: 0.0 };
        let c = Support { num_inliers: 6, residual_sum: 9.0, score: 0.0 };
        assert!(a.is_better_than(&b));
        assert!(!b.is_better_than(&a));
        assert!(c.is_better_than(&a));
        assert!(a.is_better_than(&Support::default()));
    }

    #[test]
    fn msac_prefers_smaller_truncated_cost_over_more_inliers() {
        // Threshold 1: `a` has 3 inliers but a cost of 0.9·3 + 1 = 3.7; `b` has 2 inliers and a
        // cost of 0 + 0 + 1 + 1 = 2. Inlier counting prefers `a`, MSAC prefers `b`.
        let a = Support::evaluate(&[0.9, 0.9, 0.9, 5.0], 1.0);
        let b = Support::evaluate(&[0.0, 0.0, 5.0, 5.0], 1.0);
        assert_eq!((a.num_inliers, b.num_inliers), (3, 2));
        assert!((a.score - 3.7).abs() < 1e-12 && (b.score - 2.0).abs() < 1e-12);
        assert!(a.is_better_by(&b, SupportMeasure::InlierCount));
        assert!(b.is_better_by(&a, SupportMeasure::MEstimator));
        assert!(!a.is_better_by(&b, SupportMeasure::MEstimator));
        assert!(b.is_better_by(&Support::default(), SupportMeasure::MEstimator));
    }
}
