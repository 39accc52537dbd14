//! Robust loss functions with Ceres' semantics.
//!
//! A loss ρ acts on the **squared** residual norm `s = ‖r‖²` and returns
//! `[ρ(s), ρ'(s), ρ''(s)]`. The cost of a residual block is `½ ρ(s)` (Ceres' convention),
//! and solvers use the corrected-residual scaling of Triggs et al. ("Bundle Adjustment — A
//! Modern Synthesis", §4.3, as in Ceres' `Corrector`). Every loss takes a scale `a`
//! (in the units of the residual, e.g. pixels):
//!
//! | loss | ρ(s) |
//! |---|---|
//! | Trivial | s |
//! | Huber(a) | s if s ≤ a², else 2a√s − a² |
//! | Cauchy(a) | a² log(1 + s/a²) |
//! | SoftL1(a) | 2a² (√(1 + s/a²) − 1) |
//! | Arctan(a) | a² atan(s/a²)  (Ceres' ArctanLoss uses `b = a²`) |
//! | Tukey(a) | a²/3 (1 − (1 − s/a²)³) if s ≤ a², else a²/3 |
//!
//! Note the reference code's description "Arctan(a): ρ(s) = a·atan(s/a)" (reference-notes §0)
//! is Ceres' `ArctanLoss(a)` with `b = a²` written for the scale already squared; we follow
//! Ceres' constructor argument (the scale in residual units).

use std::fmt;
use std::str::FromStr;

/// A loss evaluation failed (only dynamic plugins can fail: a panic or an error inside the plugin).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("robust loss '{loss}' failed: {message}")]
pub struct LossError {
    pub loss: String,
    pub message: String,
}

/// A robust loss on the squared residual norm `s`: returns `[ρ(s), ρ'(s), ρ''(s)]`.
///
/// Implementations must be thread-safe: solvers call `evaluate` from many threads at once.
pub trait RobustLoss: Send + Sync {
    fn evaluate(&self, s: f64) -> Result<[f64; 3], LossError>;
    /// Human-readable name, e.g. `huber(1)`.
    fn describe(&self) -> String;
}

/// The built-in loss families, named as in the config (`loss = "huber"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LossKind {
    Trivial,
    Huber,
    Cauchy,
    SoftL1,
    Arctan,
    Tukey,
}

pub const ALL_LOSS_KINDS: [LossKind; 6] =
    [LossKind::Trivial, LossKind::Huber, LossKind::Cauchy, LossKind::SoftL1, LossKind::Arctan, LossKind::Tukey];

impl LossKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Trivial => "trivial",
            Self::Huber => "huber",
            Self::Cauchy => "cauchy",
            Self::SoftL1 => "soft_l1",
            Self::Arctan => "arctan",
            Self::Tukey => "tukey",
        }
    }
}

impl fmt::Display for LossKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for LossKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let norm = s.to_ascii_lowercase().replace('-', "_");
        ALL_LOSS_KINDS
            .iter()
            .copied()
            .find(|k| k.name() == norm || (norm == "softl1" && *k == LossKind::SoftL1))
            .ok_or_else(|| {
                format!(
                    "unknown loss '{s}' (built-in: {})",
                    ALL_LOSS_KINDS.iter().map(|k| k.name()).collect::<Vec<_>>().join(", ")
                )
            })
    }
}

/// A built-in loss with its scale `a` (> 0; ignored by `Trivial`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BuiltinLoss {
    pub kind: LossKind,
    pub scale: f64,
}

impl BuiltinLoss {
    pub fn new(kind: LossKind, scale: f64) -> Result<Self, String> {
        if kind != LossKind::Trivial && !(scale.is_finite() && scale > 0.0) {
            return Err(format!("loss scale must be a positive finite number, got {scale}"));
        }
        Ok(Self { kind, scale })
    }
}

impl RobustLoss for BuiltinLoss {
    fn evaluate(&self, s: f64) -> Result<[f64; 3], LossError> {
        Ok(self.rho(s))
    }

    fn describe(&self) -> String {
        match self.kind {
            LossKind::Trivial => "trivial".to_string(),
            k => format!("{}({})", k.name(), self.scale),
        }
    }
}

impl BuiltinLoss {
    /// `[ρ(s), ρ'(s), ρ''(s)]` (infallible; see the table in the module docs).
    #[inline]
    pub fn rho(&self, s: f64) -> [f64; 3] {
        let a = self.scale;
        let b = a * a;
        match self.kind {
            LossKind::Trivial => [s, 1.0, 0.0],
            LossKind::Huber => {
                if s > b {
                    let r = s.sqrt();
                    [2.0 * a * r - b, (a / r).max(f64::MIN_POSITIVE), -0.5 * (a / r) / s]
                } else {
                    [s, 1.0, 0.0]
                }
            }
            LossKind::Cauchy => {
                let c = 1.0 / b;
                let sum = 1.0 + s * c;
                let inv = 1.0 / sum;
                [b * sum.ln(), inv.max(f64::MIN_POSITIVE), -c * inv * inv]
            }
            LossKind::SoftL1 => {
                let c = 1.0 / b;
                let sum = 1.0 + s * c;
                let tmp = sum.sqrt();
                [2.0 * b * (tmp - 1.0), (1.0 / tmp).max(f64::MIN_POSITIVE), -(c / (2.0 * tmp * sum))]
            }
            LossKind::Arctan => {
                let c = 1.0 / b;
                let sum = 1.0 + s * s * c * c;
                let inv = 1.0 / sum;
                [b * (s * c).atan(), inv.max(f64::MIN_POSITIVE), -2.0 * s * c * c * inv * inv]
            }
            LossKind::Tukey => {
                if s <= b {
                    let v = 1.0 - s / b;
                    [b / 3.0 * (1.0 - v * v * v), v * v, -2.0 * v / b]
                } else {
                    [b / 3.0, 0.0, 0.0]
                }
            }
        }
    }
}

/// A built-in loss times a weight, `ρ_w(s) = w ρ(s)` (Ceres' `ScaledLoss`): the residual block
/// counts `w` times in the cost, as an observation with `1/√w` times the noise would.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScaledLoss {
    pub loss: BuiltinLoss,
    pub weight: f64,
}

impl RobustLoss for ScaledLoss {
    fn evaluate(&self, s: f64) -> Result<[f64; 3], LossError> {
        let [r, d1, d2] = self.loss.rho(s);
        Ok([self.weight * r, (self.weight * d1).max(f64::MIN_POSITIVE), self.weight * d2])
    }

    fn describe(&self) -> String {
        format!("{} × {}", self.weight, self.loss.describe())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ρ' and ρ'' agree with central finite differences of ρ, away from the kinks.
    #[test]
    fn derivatives_match_finite_differences() {
        for kind in ALL_LOSS_KINDS {
            for &scale in &[0.5, 1.0, 3.0] {
                let loss = BuiltinLoss::new(kind, scale).unwrap();
                for &s in &[1e-3, 0.1, 0.2, 0.7, 2.0, 5.0, 30.0, 400.0] {
                    if (s - scale * scale).abs() < 1e-2 {
                        continue; // Huber / Tukey kink
                    }
                    let h = 1e-6 * s.max(1.0);
                    let [_, d1, d2] = loss.rho(s);
                    let fd1 = (loss.rho(s + h)[0] - loss.rho(s - h)[0]) / (2.0 * h);
                    let fd2 = (loss.rho(s + h)[1] - loss.rho(s - h)[1]) / (2.0 * h);
                    assert!((d1 - fd1).abs() <= 1e-6 * d1.abs().max(1.0), "{kind} a={scale} s={s}: rho' {d1} vs {fd1}");
                    assert!(
                        (d2 - fd2).abs() <= 1e-5 * d2.abs().max(1e-3),
                        "{kind} a={scale} s={s}: rho'' {d2} vs {fd2}"
                    );
                }
            }
        }
    }

    /// A scaled loss is the weight times the loss, derivatives included.
    #[test]
    fn a_scaled_loss_is_the_weight_times_the_loss() {
        let inner = BuiltinLoss::new(LossKind::Arctan, 5f64.sqrt()).unwrap();
        let scaled = ScaledLoss { loss: inner, weight: 0.25 };
        for &s in &[0.01, 1.0, 4.0, 50.0] {
            let a = inner.rho(s);
            let b = scaled.evaluate(s).unwrap();
            for k in 0..3 {
                assert!((b[k] - 0.25 * a[k]).abs() <= 1e-15 * a[k].abs().max(1.0), "s={s} k={k}: {b:?} vs {a:?}");
            }
        }
        assert_eq!(scaled.describe(), "0.25 × arctan(2.23606797749979)");
    }

    /// Every loss is ≈ s near zero (so small residuals are least squares) and monotone.
    #[test]
    fn losses_are_quadratic_near_zero_and_monotone() {
        for kind in ALL_LOSS_KINDS {
            let loss = BuiltinLoss::new(kind, 2.0).unwrap();
            let [r, d, _] = loss.rho(1e-8);
            assert!((r - 1e-8).abs() < 1e-12 && (d - 1.0).abs() < 1e-6, "{kind}");
            let mut prev = -1.0;
            for i in 0..200 {
                let v = loss.rho(i as f64 * 0.5)[0];
                assert!(v >= prev, "{kind} not monotone");
                prev = v;
            }
        }
    }

    #[test]
    fn known_values() {
        let h = BuiltinLoss::new(LossKind::Huber, 1.0).unwrap();
        assert_eq!(h.rho(4.0)[0], 3.0); // 2·1·2 − 1
        let c = BuiltinLoss::new(LossKind::Cauchy, 1.0).unwrap();
        assert!((c.rho(1.0)[0] - 2f64.ln()).abs() < 1e-15);
        let t = BuiltinLoss::new(LossKind::Tukey, 1.0).unwrap();
        assert_eq!(t.rho(10.0), [1.0 / 3.0, 0.0, 0.0]);
        assert!("Soft-L1".parse::<LossKind>().is_ok());
        assert!("geman".parse::<LossKind>().is_err());
        assert!(BuiltinLoss::new(LossKind::Huber, -1.0).is_err());
    }
}
