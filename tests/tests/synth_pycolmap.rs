//! COLMAP (pycolmap 4.2.1's global mapper) on two synthetic kinds, the anchor's baseline
//! behaviour that gluemap exists to improve on: it reconstructs `turntable` (unique textures,
//! good overlap: every relative rotation within 5°) and fails on `courtyard`, whose four
//! identical facades fold the reconstruction onto itself (every image registers, but a quarter
//! or more of the image pairs are off by ~90° or ~180°, and AUC@5 ≤ 50).
//!
//! Runs bench/synth/colmap_on_synth.py (rendering with `gluemap synth`, SIFT, exhaustive
//! matching with a fixed RANSAC seed, `pycolmap.global_mapping` with seed 0, `gluemap eval --json`)
//! at 24 images of 640×480 per kind (about 30 s on 2 cores). Not smaller: at 320×240 COLMAP's
//! turntable reconstruction is itself a coin toss (AUC@5 17, 33 and 73 in three runs, median
//! rotation error up to 70°), while at 640×480 it measured 98.6 (courtyard 20.7, 216 of 276 pairs
//! folded). Skipped without pycolmap outside CI.

use std::process::Command;

use gluemap_tests::{gluemap_binary, repo_root, require_pycolmap};

#[test]
fn colmap_reconstructs_turntable_and_fails_on_courtyard() {
    let Some(python) = require_pycolmap("colmap_reconstructs_turntable_and_fails_on_courtyard") else { return };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("results.md");
    let script = repo_root().join("bench/synth/colmap_on_synth.py");
    let status = Command::new(&python)
        .arg(&script)
        .args(["--gluemap", gluemap_binary().to_str().unwrap(), "--kinds", "turntable,courtyard", "--images", "24"])
        .args(["--size", "640x480", "--work", tmp.path().join("work").to_str().unwrap()])
        .args(["--out", out.to_str().unwrap()])
        .status()
        .expect("run colmap_on_synth.py");
    assert!(status.success(), "colmap_on_synth.py failed");
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap()).unwrap();
    let row = |kind: &str| rows.as_array().unwrap().iter().find(|r| r["kind"] == kind).unwrap().clone();
    let (tt, cy) = (row("turntable"), row("courtyard"));
    eprintln!("turntable: {tt}\ncourtyard: {cy}");
    let auc5 = |r: &serde_json::Value| r["auc"]["5"].as_f64().unwrap();
    assert!(tt["registered"].as_u64().unwrap() >= 22, "turntable: {} of 24 registered", tt["registered"]);
    // Measured 98.6 with every pair's relative-rotation error below 5° (median 0.06°).
    assert!(auc5(&tt) >= 80.0, "turntable AUC@5 {}", auc5(&tt));
    assert_eq!(tt["pairs_rot_err_lt5"], tt["pairs"], "turntable: some relative rotations are off by 5° or more");
    // Courtyard: folded by the 90° symmetry — many pairs off by ~90° or ~180°, low AUC.
    assert!(auc5(&cy) <= 50.0, "courtyard AUC@5 {}: COLMAP was not fooled by the symmetric facades", auc5(&cy));
    let folded = cy["pairs_rot_err_near_90_180"].as_u64().unwrap_or(0) as f64;
    let pairs = cy["pairs"].as_u64().unwrap_or(1) as f64;
    assert!(folded >= 0.25 * pairs, "courtyard: only {folded} of {pairs} pairs are off by ~90°/180°");
}
