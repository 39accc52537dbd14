//! The result of an evaluation, as JSON and as text.

use std::fmt;

use serde_json::{json, Map, Value};

use super::ate::AteReport;
use super::protocol::Protocol;
use super::umeyama::UmeyamaError;

#[derive(Debug, Clone, PartialEq)]
pub struct EvalReport {
    pub protocol: Protocol,
    /// Ground-truth images registered in the estimate (matched by name).
    pub registered: usize,
    /// Ground-truth images (registered in the ground truth).
    pub total: usize,
    /// `(threshold in degrees, AUC in percent)`, in the order the thresholds were given.
    pub auc: Vec<(f64, f64)>,
    /// Number of error entries the AUC integrates (pairs; for gluemap-ref, ordered pairs
    /// including self pairs).
    pub n_pairs: usize,
    /// Medians over the same entries as the AUC (None without entries).
    pub median_rotation_error_deg: Option<f64>,
    pub median_translation_error_deg: Option<f64>,
    /// Absolute trajectory error over images registered in both models.
    pub ate: Option<AteReport>,
    /// Why [`Self::ate`] is None (fewer than 3 common images, collinear centres, …).
    pub ate_error: Option<UmeyamaError>,
    /// Number of estimated components (sub-models) scored together; 1 for a plain model.
    pub components: usize,
    /// Images with a pose in the largest component (all names, GT or not).
    pub largest_component: usize,
}

/// A threshold as a JSON key: `1` → `"1"`, `2.5` → `"2.5"` (Rust's shortest round-trip
/// formatting, which has no trailing `.0`).
pub fn threshold_key(t: f64) -> String {
    format!("{t}")
}

/// A finite number as JSON, anything else as `null`.
fn num(v: f64) -> Value {
    serde_json::Number::from_f64(v).map(Value::Number).unwrap_or(Value::Null)
}

fn opt(v: Option<f64>) -> Value {
    v.map(num).unwrap_or(Value::Null)
}

impl EvalReport {
    /// The AUC at a threshold, if it was computed.
    pub fn auc_at(&self, threshold_deg: f64) -> Option<f64> {
        self.auc.iter().find(|(t, _)| *t == threshold_deg).map(|(_, a)| *a)
    }

    fn auc_json(&self) -> Value {
        let mut m = Map::new();
        for &(t, a) in &self.auc {
            m.insert(threshold_key(t), num(a));
        }
        Value::Object(m)
    }

    fn ate_json(&self) -> Value {
        match &self.ate {
            None => Value::Null,
            Some(a) => {
                let q = a.gt_from_est.rotation.quaternion();
                let t = a.gt_from_est.translation;
                json!({
                    "n_images": a.n_images,
                    "position_rmse": num(a.position_rmse),
                    "position_mean": num(a.position_mean),
                    "position_median": num(a.position_median),
                    "rotation_rmse_deg": num(a.rotation_rmse_deg),
                    "rotation_mean_deg": num(a.rotation_mean_deg),
                    "rotation_median_deg": num(a.rotation_median_deg),
                    "sim3_gt_from_est": {
                        "scale": num(a.gt_from_est.scale),
                        "qvec_wxyz": [num(q.w), num(q.i), num(q.j), num(q.k)],
                        "tvec": [num(t.x), num(t.y), num(t.z)],
                    },
                })
            }
        }
    }

    /// The report's fields as `(key, value)` in their canonical order: `registered`, `total`,
    /// `auc` (threshold keys as [`threshold_key`]), `protocol`, then the extra keys
    /// `n_pairs`, `median_rotation_error_deg`, `median_translation_error_deg`, `ate`, `ate_error`,
    /// `components`, `largest_component`.
    fn fields(&self) -> Vec<(&'static str, Value)> {
        vec![
            ("registered", json!(self.registered)),
            ("total", json!(self.total)),
            ("auc", self.auc_json()),
            ("protocol", json!(self.protocol.name())),
            ("n_pairs", json!(self.n_pairs)),
            ("median_rotation_error_deg", opt(self.median_rotation_error_deg)),
            ("median_translation_error_deg", opt(self.median_translation_error_deg)),
            ("ate", self.ate_json()),
            ("ate_error", self.ate_error.as_ref().map(|e| json!(e.to_string())).unwrap_or(Value::Null)),
            ("components", json!(self.components)),
            ("largest_component", json!(self.largest_component)),
        ]
    }

    /// `{"registered": R, "total": N, "auc": {"1": a, "3": b, "5": c}, "protocol": "colmap", …}`.
    ///
    /// Non-finite numbers become `null`. A `serde_json::Value` object keeps its keys sorted
    /// (the workspace does not enable serde_json's `preserve_order`); use
    /// [`Self::to_json_string`] for text with the keys in the canonical order.
    pub fn to_json(&self) -> Value {
        Value::Object(self.fields().into_iter().map(|(k, v)| (k.to_string(), v)).collect())
    }

    /// [`Self::to_json`] as compact JSON text with the top-level keys and the `auc` keys in
    /// their canonical order (`registered`, `total`, `auc`, `protocol`, …; thresholds as given).
    pub fn to_json_string(&self) -> String {
        let auc = self
            .auc
            .iter()
            .map(|&(t, a)| format!("{}:{}", Value::String(threshold_key(t)), num(a)))
            .collect::<Vec<_>>()
            .join(",");
        let body =
            self.fields()
                .into_iter()
                .map(|(k, v)| {
                    if k == "auc" {
                        format!("\"auc\":{{{auc}}}")
                    } else {
                        format!("{}:{}", Value::String(k.into()), v)
                    }
                })
                .collect::<Vec<_>>()
                .join(",");
        format!("{{{body}}}")
    }
}

impl fmt::Display for EvalReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "protocol {}: {}/{} images registered, {} pairs, {} component{} (largest {} images)",
            self.protocol,
            self.registered,
            self.total,
            self.n_pairs,
            self.components,
            if self.components == 1 { "" } else { "s" },
            self.largest_component
        )?;
        let aucs: Vec<String> = self.auc.iter().map(|&(t, a)| format!("AUC@{}° {:.2}", threshold_key(t), a)).collect();
        writeln!(f, "  {}", if aucs.is_empty() { "no thresholds".to_string() } else { aucs.join("  ") })?;
        match (self.median_rotation_error_deg, self.median_translation_error_deg) {
            (Some(r), Some(t)) => writeln!(f, "  median rotation error {r:.3}°, median translation error {t:.3}°")?,
            _ => writeln!(f, "  no pairs to measure")?,
        }
        match (&self.ate, &self.ate_error) {
            (Some(a), _) => write!(
                f,
                "  ATE over {} images (Sim3 scale {:.4}): position RMSE {:.4} / mean {:.4} / median {:.4} (GT units), rotation RMSE {:.3}° / mean {:.3}° / median {:.3}°",
                a.n_images, a.gt_from_est.scale, a.position_rmse, a.position_mean, a.position_median, a.rotation_rmse_deg, a.rotation_mean_deg, a.rotation_median_deg
            ),
            (None, Some(e)) => write!(f, "  ATE not available: {e}"),
            (None, None) => write!(f, "  ATE not available"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report() -> EvalReport {
        EvalReport {
            protocol: Protocol::Colmap,
            registered: 9,
            total: 11,
            auc: vec![(1.0, 12.5), (3.0, 40.0), (5.0, 55.25), (2.5, 33.0)],
            n_pairs: 55,
            median_rotation_error_deg: Some(0.5),
            median_translation_error_deg: Some(1.5),
            ate: None,
            ate_error: Some(UmeyamaError::TooFewPoints(2)),
            components: 2,
            largest_component: 7,
        }
    }

    #[test]
    fn threshold_keys_have_no_trailing_zero() {
        assert_eq!(threshold_key(1.0), "1");
        assert_eq!(threshold_key(30.0), "30");
        assert_eq!(threshold_key(2.5), "2.5");
        assert_eq!(threshold_key(0.1), "0.1");
    }

    #[test]
    fn json_has_the_agreed_shape() {
        let v = report().to_json();
        assert_eq!(v["registered"], json!(9));
        assert_eq!(v["total"], json!(11));
        assert_eq!(v["protocol"], json!("colmap"));
        assert_eq!(v["auc"], json!({"1": 12.5, "3": 40.0, "5": 55.25, "2.5": 33.0}));
        assert_eq!(v["n_pairs"], json!(55));
        assert_eq!(v["ate"], Value::Null);
        assert!(v["ate_error"].as_str().unwrap().contains("2 point"));
        assert_eq!(v["components"], json!(2));
        assert_eq!(v["largest_component"], json!(7));
    }

    #[test]
    fn json_text_keeps_the_canonical_order() {
        let s = report().to_json_string();
        assert!(
            s.starts_with(r#"{"registered":9,"total":11,"auc":{"1":12.5,"3":40.0,"5":55.25,"2.5":33.0},"protocol":"colmap","n_pairs":55,"#),
            "{s}"
        );
        let back: Value = serde_json::from_str(&s).unwrap();
        assert_eq!(back, report().to_json());
    }

    #[test]
    fn display_always_shows_registered_over_total() {
        let text = report().to_string();
        assert!(text.contains("9/11 images registered"), "{text}");
        assert!(text.contains("AUC@2.5° 33.00"), "{text}");
        assert!(text.contains("2 components (largest 7 images)"), "{text}");
        assert!(text.contains("ATE not available"), "{text}");
        let mut empty = report();
        empty.registered = 0;
        empty.median_rotation_error_deg = None;
        empty.median_translation_error_deg = None;
        assert!(empty.to_string().contains("0/11 images registered"));
        empty.components = 1;
        assert!(empty.to_string().contains(", 1 component (largest 7 images)"));
    }
}
