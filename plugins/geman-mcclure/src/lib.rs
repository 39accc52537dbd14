//! An external gluemap plugin: the Geman–McClure robust loss, built as a `cdylib`.
//!
//! With scale `a` (residual units) and `b = a²`, on the squared norm `s`:
//!
//! ρ(s) = b·s / (b + s),  ρ'(s) = b² / (b + s)²,  ρ''(s) = −2b² / (b + s)³.
//!
//! ρ ≈ s for small residuals and saturates at `b` (a redescending loss, the one GLOMAP uses for
//! rotation averaging). Config: `{ scale = 1.0 }` (positive, finite).
//!
//! This crate is also the worked example of the plugin ABI (docs/plugins.md): the loss is plain
//! Rust behind [`gluemap_core::plugin::abi::LossPlugin`]; `export_loss_plugin!` makes the C ABI.

use gluemap_core::plugin::abi::{LossPlugin, PluginState};

pub struct GemanMcClure {
    b: f64,
}

impl PluginState for GemanMcClure {
    fn create(config: &toml::Table) -> Result<Self, String> {
        for key in config.keys() {
            if key != "scale" {
                return Err(format!("unknown option '{key}' (geman_mcclure takes only 'scale')"));
            }
        }
        let scale = match config.get("scale") {
            None => 1.0,
            Some(toml::Value::Float(v)) => *v,
            Some(toml::Value::Integer(v)) => *v as f64,
            Some(other) => return Err(format!("'scale' must be a number, got {other}")),
        };
        if !(scale.is_finite() && scale > 0.0) {
            return Err(format!("'scale' must be positive and finite, got {scale}"));
        }
        Ok(Self { b: scale * scale })
    }
}

impl LossPlugin for GemanMcClure {
    fn evaluate(&self, s: f64) -> Result<[f64; 3], String> {
        // A squared norm is never NaN or negative in a correct caller; treat it as a bug
        // (this is also how the host's panic handling is exercised in the tests).
        assert!(s >= 0.0, "geman_mcclure: squared norm must be >= 0, got {s}");
        let d = self.b + s;
        let b2 = self.b * self.b;
        Ok([self.b * s / d, b2 / (d * d), -2.0 * b2 / (d * d * d)])
    }
}

gluemap_core::export_loss_plugin!(
    GemanMcClure,
    c"geman_mcclure",
    c"Geman-McClure robust loss (example external plugin)"
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_match_finite_differences() {
        let mut cfg = toml::Table::new();
        cfg.insert("scale".into(), toml::Value::Float(2.0));
        let l = GemanMcClure::create(&cfg).unwrap();
        for &s in &[0.01f64, 0.5, 3.0, 40.0] {
            let h = 1e-6 * s.max(1.0);
            let [_, d1, d2] = l.evaluate(s).unwrap();
            let fd1 = (l.evaluate(s + h).unwrap()[0] - l.evaluate(s - h).unwrap()[0]) / (2.0 * h);
            let fd2 = (l.evaluate(s + h).unwrap()[1] - l.evaluate(s - h).unwrap()[1]) / (2.0 * h);
            assert!((d1 - fd1).abs() < 1e-7 * d1.abs().max(1.0));
            assert!((d2 - fd2).abs() < 1e-6 * d2.abs().max(1e-3));
        }
    }
}
