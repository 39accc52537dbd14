//! Stage caches under `<out>/cache/<stage>/` and atomic writes.
//!
//! Every stage has a [`StageKey`]: the hash of the configuration keys it reads, the hash of its
//! inputs (the previous stages' output hashes) and the cache format version. The stage's
//! `manifest.json` records the key and whether the stage completed, plus the hash of its output
//! (which is the next stage's input hash). A rerun:
//! * skips a completed stage whose key matches (its output is read back from the cache);
//! * resumes an interrupted stage whose key matches (its partial outputs — database rows,
//!   per-star files — are valid because they were written under the same key);
//! * discards and recomputes a stage whose key differs.
//!
//! Files are written to a temporary sibling and renamed ([`write_atomic`]), so a `kill -9` at any
//! moment leaves either the old file or the new one, never a half-written file a rerun would trust.

use std::io::Write;
use std::path::{Path, PathBuf};

use gluemap_interop::replace_dir::{replace_dir, Carry};
use serde::{Deserialize, Serialize};

use crate::error::PipelineError;

/// Version of every cache format; bump when a stage's output encoding changes.
pub const CACHE_VERSION: u32 = 1;

/// 64-bit FNV-1a, as hex (stable across runs and platforms; not cryptographic).
pub fn hash_bytes(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Incremental FNV-1a over several pieces (each piece length-prefixed, so ("ab","c") ≠ ("a","bc")).
#[derive(Debug, Clone)]
pub struct Hasher(u64);

impl Default for Hasher {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Hasher {
    pub fn update(&mut self, bytes: &[u8]) -> &mut Self {
        for &b in (bytes.len() as u64).to_le_bytes().iter().chain(bytes) {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
        self
    }

    pub fn update_str(&mut self, s: &str) -> &mut Self {
        self.update(s.as_bytes())
    }

    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

/// What a stage's output depends on.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageKey {
    pub stage: String,
    pub version: u32,
    pub config_hash: String,
    pub inputs_hash: String,
}

/// `<out>/cache/<stage>/manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageManifest {
    pub key: StageKey,
    pub complete: bool,
    /// Hash of the stage's output (set when complete).
    pub output_hash: String,
}

/// Where a stage keeps its cache.
#[derive(Debug, Clone)]
pub struct StageCache {
    pub dir: PathBuf,
}

/// What a stage should do, given its cache.
#[derive(Debug, Clone, PartialEq)]
pub enum CacheState {
    /// Completed under this key: reuse (output hash given).
    Complete(String),
    /// Started under this key and interrupted: resume.
    Partial,
    /// Nothing valid: start fresh.
    Fresh,
}

impl StageCache {
    pub fn new(out: &Path, stage: &str) -> Self {
        Self { dir: out.join("cache").join(stage) }
    }

    fn manifest_path(&self) -> PathBuf {
        self.dir.join("manifest.json")
    }

    /// Whether this stage ever started in this output folder (a manifest file exists, readable
    /// or not).
    pub fn has_manifest(&self) -> bool {
        self.manifest_path().exists()
    }

    pub fn read_manifest(&self) -> Option<StageManifest> {
        let text = std::fs::read_to_string(self.manifest_path()).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// The state of the cache for `key`; `force` (a `--from` at or before this stage) discards it.
    pub fn state(&self, key: &StageKey, force: bool) -> CacheState {
        if force {
            return CacheState::Fresh;
        }
        match self.read_manifest() {
            Some(m) if &m.key == key && m.complete => CacheState::Complete(m.output_hash),
            Some(m) if &m.key == key => CacheState::Partial,
            _ => CacheState::Fresh,
        }
    }

    /// Starts the stage under `key`: a fresh start clears the folder first.
    pub fn begin(&self, key: &StageKey, fresh: bool) -> Result<(), PipelineError> {
        if fresh && self.dir.exists() {
            std::fs::remove_dir_all(&self.dir)
                .map_err(|e| PipelineError::failed("cache", format!("{}: cannot clear: {e}", self.dir.display())))?;
        }
        create_dir(&self.dir)?;
        let m = StageManifest { key: key.clone(), complete: false, output_hash: String::new() };
        write_json(&self.manifest_path(), &m)
    }

    /// Marks the stage complete with its output hash.
    pub fn complete(&self, key: &StageKey, output_hash: &str) -> Result<(), PipelineError> {
        let m = StageManifest { key: key.clone(), complete: true, output_hash: output_hash.to_string() };
        write_json(&self.manifest_path(), &m)
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
}

pub fn create_dir(dir: &Path) -> Result<(), PipelineError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| PipelineError::failed("output", format!("{}: cannot create: {e}", dir.display())))
}

/// Writes `bytes` to `path` atomically: a temporary sibling, flushed and synced, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), PipelineError> {
    let fail = |e: std::io::Error| PipelineError::failed("output", format!("{}: cannot write: {e}", path.display()));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    {
        let mut f = std::fs::File::create(&tmp).map_err(fail)?;
        f.write_all(bytes).map_err(fail)?;
        f.sync_all().map_err(fail)?;
    }
    std::fs::rename(&tmp, path).map_err(fail)
}

pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), PipelineError> {
    let text = serde_json::to_vec_pretty(value)
        .map_err(|e| PipelineError::failed("output", format!("{}: cannot encode: {e}", path.display())))?;
    write_atomic(path, &text)
}

pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, PipelineError> {
    let text = std::fs::read(path)
        .map_err(|e| PipelineError::failed("cache", format!("{}: cannot read: {e}", path.display())))?;
    serde_json::from_slice(&text)
        .map_err(|e| PipelineError::failed("cache", format!("{}: corrupt cache file: {e}", path.display())))
}

/// Replaces the folder `dst` by a folder filled by `fill` (written to a temporary sibling first,
/// then exchanged with `dst`: [`gluemap_interop::replace_dir`]), so `dst` is always either the
/// old folder or the complete new one.
pub fn replace_dir_atomic(
    dst: &Path,
    fill: impl FnOnce(&Path) -> Result<(), PipelineError>,
) -> Result<(), PipelineError> {
    replace_dir(dst, Carry::Nothing, |p, e| PipelineError::failed("output", format!("{}: {e}", p.display())), fill)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hashes_are_stable_and_length_prefixed() {
        assert_eq!(hash_bytes(b""), "cbf29ce484222325");
        assert_eq!(hash_bytes(b"a"), "af63dc4c8601ec8c");
        let mut a = Hasher::default();
        a.update_str("ab").update_str("c");
        let mut b = Hasher::default();
        b.update_str("a").update_str("bc");
        assert_ne!(a.hex(), b.hex());
    }

    #[test]
    fn stage_states_follow_the_manifest() {
        let dir = tempfile::tempdir().unwrap();
        let cache = StageCache::new(dir.path(), "local");
        let key = StageKey { stage: "local".into(), version: 1, config_hash: "c".into(), inputs_hash: "i".into() };
        assert_eq!(cache.state(&key, false), CacheState::Fresh);
        cache.begin(&key, true).unwrap();
        std::fs::write(cache.path("star.json"), b"{}").unwrap();
        assert_eq!(cache.state(&key, false), CacheState::Partial);
        cache.complete(&key, "out").unwrap();
        assert_eq!(cache.state(&key, false), CacheState::Complete("out".into()));
        assert_eq!(cache.state(&key, true), CacheState::Fresh);
        let other = StageKey { config_hash: "d".into(), ..key.clone() };
        assert_eq!(cache.state(&other, false), CacheState::Fresh);
        cache.begin(&other, true).unwrap();
        assert!(!cache.path("star.json").exists(), "a fresh start clears the stage's files");
    }

    #[test]
    fn directory_replacement_is_whole() {
        let dir = tempfile::tempdir().unwrap();
        let dst = dir.path().join("sparse");
        std::fs::create_dir(&dst).unwrap();
        std::fs::write(dst.join("old.txt"), b"old").unwrap();
        let err = replace_dir_atomic(&dst, |_| Err(PipelineError::bad("fail"))).unwrap_err();
        assert!(err.is_bad_input());
        assert!(dst.join("old.txt").exists(), "a failed fill keeps the old folder");
        replace_dir_atomic(&dst, |tmp| write_atomic(&tmp.join("new.txt"), b"new")).unwrap();
        assert!(dst.join("new.txt").exists() && !dst.join("old.txt").exists());
    }
}
