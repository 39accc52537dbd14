//! A 2D translation `x₂ = x₁ + t` (COLMAP's `TranslationTransformEstimator<2>`, used by watermark
//! detection): one correspondence is a minimal sample; the least-squares estimate is the mean of
//! `x₂ − x₁`. Residual: `‖x₁ + t − x₂‖²`.

use nalgebra::Vector2;

use super::ransac::Estimator;

#[derive(Debug, Clone, Copy, Default)]
pub struct Translation2;

impl Estimator for Translation2 {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = Vector2<f64>;
    const MIN_NUM_SAMPLES: usize = 1;

    fn estimate(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<Vector2<f64>>) {
        if x.is_empty() || x.len() != y.len() {
            return;
        }
        let sum = x.iter().zip(y).fold(Vector2::zeros(), |acc, (a, b)| acc + (b - a));
        models.push(sum / x.len() as f64);
    }

    fn residuals(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], t: &Vector2<f64>, residuals: &mut [f64]) {
        for ((r, a), b) in residuals.iter_mut().zip(x).zip(y) {
            *r = (a + t - b).norm_squared();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_translation() {
        let x = [Vector2::new(0.0, 0.0), Vector2::new(1.0, 1.0)];
        let y = [Vector2::new(2.0, 3.0), Vector2::new(3.0, 4.0)];
        let mut m = Vec::new();
        Translation2.estimate(&x, &y, &mut m);
        assert_eq!(m, vec![Vector2::new(2.0, 3.0)]);
        let mut r = [0.0; 2];
        Translation2.residuals(&x, &y, &m[0], &mut r);
        assert_eq!(r, [0.0, 0.0]);
    }
}
