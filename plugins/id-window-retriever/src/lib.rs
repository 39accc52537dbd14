//! An external gluemap plugin: a retriever that pairs every two images whose ids are at most
//! `window` apart (config `{ window = 2 }`, a positive integer), and optionally only images
//! with at least `min_keypoints` features (default 0). Built as a `cdylib`.
//!
//! It is the worked example of a retriever behind the plugin ABI (docs/plugins.md): plain Rust
//! behind [`gluemap_core::plugin::abi::RetrieverPlugin`], made a C ABI by
//! `export_retriever_plugin!`. Its pairs are predictable from the ids alone, so a test can check
//! that the view graph it produces is the one asked for.

use gluemap_core::plugin::abi::{PluginState, RetrievalImage, RetrieverPlugin};
use gluemap_core::plugin::HOST_OPTION_KEYS;

#[derive(Debug)]
pub struct IdWindowRetriever {
    window: u32,
    min_keypoints: usize,
}

fn positive_integer(config: &toml::Table, key: &str, default: i64, min: i64) -> Result<i64, String> {
    match config.get(key) {
        None => Ok(default),
        Some(toml::Value::Integer(v)) if *v >= min => Ok(*v),
        Some(other) => Err(format!("'{key}' must be an integer ≥ {min}, got {other}")),
    }
}

impl PluginState for IdWindowRetriever {
    fn create(config: &toml::Table) -> Result<Self, String> {
        if let Some(key) = config
            .keys()
            .find(|k| !["window", "min_keypoints"].contains(&k.as_str()) && !HOST_OPTION_KEYS.contains(&k.as_str()))
        {
            return Err(format!("unknown option '{key}' (id_window takes 'window' and 'min_keypoints')"));
        }
        let window = positive_integer(config, "window", 2, 1)?;
        let min_keypoints = positive_integer(config, "min_keypoints", 0, 0)?;
        Ok(Self {
            window: u32::try_from(window).map_err(|_| format!("'window' {window} is too large"))?,
            min_keypoints: min_keypoints as usize,
        })
    }
}

impl RetrieverPlugin for IdWindowRetriever {
    fn candidate_pairs(&self, images: &[RetrievalImage<'_>]) -> Result<Vec<(u32, u32)>, String> {
        let mut ids: Vec<u32> =
            images.iter().filter(|im| im.keypoints.len() >= self.min_keypoints).map(|im| im.image_id).collect();
        ids.sort_unstable();
        let mut pairs = Vec::new();
        for (k, &a) in ids.iter().enumerate() {
            for &b in &ids[k + 1..] {
                if b - a > self.window {
                    break;
                }
                pairs.push((a, b));
            }
        }
        Ok(pairs)
    }
}

gluemap_core::export_retriever_plugin!(
    IdWindowRetriever,
    c"id_window",
    c"pairs of images whose ids are at most `window` apart (example external plugin)"
);

#[cfg(test)]
mod tests {
    use super::*;

    fn image(id: u32, keypoints: &[[f32; 4]]) -> RetrievalImage<'_> {
        RetrievalImage { image_id: id, name: "x.png", keypoints, descriptor_dim: 128, descriptors: &[] }
    }

    #[test]
    fn pairs_within_the_window_only() {
        let mut cfg = toml::Table::new();
        cfg.insert("window".into(), toml::Value::Integer(2));
        let r = IdWindowRetriever::create(&cfg).unwrap();
        let kp = [[1.0, 2.0, 1.0, 0.0]];
        let images: Vec<_> = [5, 1, 2, 3, 9].iter().map(|&i| image(i, &kp)).collect();
        assert_eq!(r.candidate_pairs(&images).unwrap(), vec![(1, 2), (1, 3), (2, 3), (3, 5)]);
        cfg.insert("window".into(), toml::Value::Integer(0));
        assert!(IdWindowRetriever::create(&cfg).is_err());
        cfg.remove("window");
        cfg.insert("radius".into(), toml::Value::Integer(3));
        assert!(IdWindowRetriever::create(&cfg).unwrap_err().contains("unknown option 'radius'"));
    }
}
