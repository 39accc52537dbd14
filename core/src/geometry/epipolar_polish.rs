//! Robust final refinement ("polish") of a verified epipolar model — gluemap's step after COLMAP's
//! LO-RANSAC, not part of COLMAP.
//!
//! LO-RANSAC ranks hypotheses by a truncated cost at `max_error` (COLMAP's 4 px), so every match up
//! to 4 px off its epipolar line pulls on the stored model with full weight, although SIFT
//! keypoints are accurate to a fraction of a pixel and most 2–4 px "inliers" are near-misses. The
//! polish minimizes the Cauchy cost of the Sampson errors `rᵢ` over the correspondences within
//! `max_error` of the current model,
//!
//! ```text
//! E(F) = Σᵢ c² log(1 + rᵢ(F)² / c²),   c = cauchy_scale · max_error,
//! ```
//!
//! by iteratively reweighted least squares: each round fixes `wᵢ = 1 / (1 + rᵢ² / c²)` (the Cauchy
//! weight, `ρ'(r²)`) and refines `Σ wᵢ rᵢ²` on the rank-2 manifold
//! ([`refine_fundamental_normalized_weighted`] for `F` on pixels,
//! [`refine_sampson_weighted`] for `E` on normalized coordinates), then re-selects the
//! correspondences within `max_error`. The polished model is kept only if its MSAC score
//! (`Σ min(rᵢ², max_error²)` over all correspondences, the score RANSAC ranked by) is no worse than
//! `1 + max_score_increase` times the RANSAC model's — a safeguard against a drift onto a different
//! structure.

use nalgebra::{Matrix3, Vector2};

use super::sampson::squared_sampson_error;
use super::sampson_refine::{
    refine_fundamental_normalized_weighted, refine_sampson_weighted, EpipolarKind, SampsonRefineOptions,
};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpipolarPolishOptions {
    /// Cauchy scale `c` as a fraction of the RANSAC threshold `max_error`.
    pub cauchy_scale: f64,
    /// IRLS rounds (weights recomputed, correspondences re-selected each round).
    pub rounds: usize,
    /// Levenberg–Marquardt iterations per round.
    pub iterations_per_round: usize,
    /// The polished model is refused if its MSAC score exceeds the input's by more than this fraction.
    pub max_score_increase: f64,
}

impl Default for EpipolarPolishOptions {
    fn default() -> Self {
        Self { cauchy_scale: 0.25, rounds: 4, iterations_per_round: 10, max_score_increase: 0.05 }
    }
}

/// MSAC score `Σ min(rᵢ², t²)` of a model over all correspondences.
fn msac_score(model: &Matrix3<f64>, x1: &[Vector2<f64>], x2: &[Vector2<f64>], max_error: f64) -> f64 {
    let t2 = max_error * max_error;
    x1.iter().zip(x2).map(|(a, b)| squared_sampson_error(model, a, b).min(t2)).sum()
}

/// Polishes `model` (an `F` on pixel correspondences or an `E` on normalized ones) with the Cauchy
/// IRLS described in the module docs. Returns the polished model (unit Frobenius norm) or `None`
/// when it was not better (the caller keeps the RANSAC model).
pub fn polish_epipolar(
    model: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    max_error: f64,
    kind: EpipolarKind,
    options: &EpipolarPolishOptions,
) -> Option<Matrix3<f64>> {
    if x1.len() != x2.len() || !(max_error > 0.0) || options.rounds == 0 {
        return None;
    }
    let t2 = max_error * max_error;
    let c2 = (options.cauchy_scale * max_error).powi(2);
    let refine = SampsonRefineOptions { max_iterations: options.iterations_per_round, ..Default::default() };
    let mut current = *model;
    let (mut in1, mut in2, mut weights) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..options.rounds {
        in1.clear();
        in2.clear();
        weights.clear();
        for (a, b) in x1.iter().zip(x2) {
            let r2 = squared_sampson_error(&current, a, b);
            if r2 <= t2 {
                in1.push(*a);
                in2.push(*b);
                weights.push(1.0 / (1.0 + r2 / c2));
            }
        }
        let next = match kind {
            EpipolarKind::Fundamental => {
                refine_fundamental_normalized_weighted(&current, &in1, &in2, Some(&weights), &refine)
            }
            EpipolarKind::Essential => refine_sampson_weighted(&current, &in1, &in2, Some(&weights), kind, &refine),
        };
        match next {
            Some(m) => current = m,
            None => break,
        }
    }
    let before = msac_score(model, x1, x2, max_error);
    let after = msac_score(&current, x1, x2, max_error);
    (current != *model && after <= before * (1.0 + options.max_score_increase)).then_some(current)
}

#[cfg(test)]
mod tests {
    use super::super::test_util::random_pixel_pair;
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Angle-free accuracy measure: RMS Sampson error of a model on the noise-free correspondences.
    fn rms_on(model: &Matrix3<f64>, x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> f64 {
        (x1.iter().zip(x2).map(|(a, b)| squared_sampson_error(model, a, b)).sum::<f64>() / x1.len() as f64).sqrt()
    }

    #[test]
    fn polish_beats_plain_least_squares_when_near_miss_outliers_sit_inside_the_threshold() {
        // 0.5 px noise on the inliers, 30 % of the matches displaced by 1.5-3.5 px: they stay
        // inside the 4 px threshold and bias a plain least-squares refit; the Cauchy polish
        // down-weights them. Compared on the noise-free points.
        let mut wins = 0;
        for seed in 0..8 {
            let (f_true, clean1, clean2) = random_pixel_pair(100 + seed, 300, 0.0);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let noisy2: Vec<Vector2<f64>> = clean2
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let sigma = 0.5;
                    let mut d = Vector2::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5) * sigma * 3.4;
                    if i % 10 < 3 {
                        let a = rng.random::<f64>() * std::f64::consts::TAU;
                        d = Vector2::new(a.cos(), a.sin()) * (1.5 + 2.0 * rng.random::<f64>());
                    }
                    p + d
                })
                .collect();
            let opts = SampsonRefineOptions { max_iterations: 25, ..Default::default() };
            let ls = refine_fundamental_normalized_weighted(&f_true, &clean1, &noisy2, None, &opts).unwrap();
            let polished = polish_epipolar(&ls, &clean1, &noisy2, 4.0, EpipolarKind::Fundamental, &Default::default())
                .unwrap_or(ls);
            let (e_ls, e_pol) = (rms_on(&ls, &clean1, &clean2), rms_on(&polished, &clean1, &clean2));
            assert!(polished.determinant().abs() < 1e-10, "rank 2 kept");
            if e_pol < e_ls {
                wins += 1;
            }
        }
        assert!(wins >= 7, "the polish was more accurate on only {wins} of 8 pairs");
    }

    #[test]
    fn polish_keeps_exact_data_exact_and_refuses_nothing_useful() {
        let (f_true, x1, x2) = random_pixel_pair(7, 80, 0.0);
        let f = f_true / f_true.norm();
        if let Some(p) = polish_epipolar(&f, &x1, &x2, 4.0, EpipolarKind::Fundamental, &Default::default()) {
            assert!(super::super::test_util::same_up_to_scale(&p, &f, 1e-6));
        }
        assert!(polish_epipolar(&f, &x1, &x2[..10], 4.0, EpipolarKind::Fundamental, &Default::default()).is_none());
        assert!(polish_epipolar(&f, &x1, &x2, 0.0, EpipolarKind::Fundamental, &Default::default()).is_none());
    }
}
