//! Anchor of rotation averaging against COLMAP's (pycolmap 4.2.1 `run_rotation_averaging`) on
//! identical relative rotations: a 200-image ring, 25 neighbours per star, 1° rotation noise,
//! 10 % outlier stars. pycolmap gets one edge per pair (the highest-overlap star edge, the
//! official GLUEMAP selection); ours runs on the same edges. Both are scored by
//! `tests/python/motion_averaging_anchor.py` (per-image error after chordal alignment). Asserts
//! ours ≤ pycolmap's median error; times are printed (too noisy on a shared machine to assert).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::Instant;

use gluemap_core::estimators::rotation_averaging::{average_rotations, RelativeRotation, RotationAveragingOptions};
use gluemap_core::estimators::star_simulation::{ring_scene, simulate_stars, StarSimulationOptions};
use gluemap_tests::{python_script, require_pycolmap, run_python};

#[test]
fn rotation_averaging_is_at_least_as_accurate_as_pycolmap() {
    let Some(py) = require_pycolmap("rotation_averaging_is_at_least_as_accurate_as_pycolmap") else { return };
    let gt = ring_scene(200, 21);
    let opts = StarSimulationOptions {
        rotation_noise_deg: 1.0,
        direction_noise_deg: 2.0,
        outlier_star_fraction: 0.1,
        seed: 1,
        ..Default::default()
    };
    let sim = simulate_stars(&gt, &opts).unwrap();
    let ids = gt.registered_image_ids();
    let index: BTreeMap<u32, usize> = ids.iter().enumerate().map(|(k, &id)| (id, k)).collect();
    let dir = tempfile::tempdir().unwrap();

    let mut text = String::new();
    for &id in &ids {
        let q = gt.cam_from_world(id).unwrap().quat_wxyz();
        writeln!(text, "{id} {} {} {} {}", q[0], q[1], q[2], q[3]).unwrap();
    }
    std::fs::write(dir.path().join("gt.txt"), text).unwrap();

    // All star edges, and per unordered pair the one of highest overlap (first wins ties).
    let mut all = Vec::new();
    for star in &sim.stars.stars {
        for k in 1..star.views.len() {
            let (i, j) = (index[&star.views[0].image_id], index[&star.views[k].image_id]);
            all.push(RelativeRotation {
                i,
                j,
                rotation: star.member_from_center(k).rotation,
                weight: star.views[k].overlap,
            });
        }
    }
    let mut best: BTreeMap<(usize, usize), RelativeRotation> = BTreeMap::new();
    for e in &all {
        let o = if e.i < e.j {
            *e
        } else {
            RelativeRotation { i: e.j, j: e.i, rotation: e.rotation.inverse(), weight: e.weight }
        };
        if best.get(&(o.i, o.j)).is_none_or(|b| b.weight < o.weight) {
            best.insert((o.i, o.j), o);
        }
    }
    let pairs: Vec<RelativeRotation> = best.into_values().collect();
    let mut text = String::new();
    for e in &pairs {
        let q = e.rotation.quaternion();
        writeln!(text, "{} {} {} {} {} {} {}", ids[e.i], ids[e.j], q.w, q.i, q.j, q.k, e.weight).unwrap();
    }
    std::fs::write(dir.path().join("pairs.txt"), text).unwrap();

    let mut timing = String::new();
    for (name, edges) in [("pairs", &pairs), ("all", &all)] {
        let t = Instant::now();
        let res = average_rotations(ids.len(), edges, &RotationAveragingOptions::default()).unwrap();
        let secs = t.elapsed().as_secs_f64();
        let mut text = String::new();
        let c = &res.components[0];
        for (&v, r) in c.nodes.iter().zip(&c.rotations) {
            let q = r.quaternion();
            writeln!(text, "{} {} {} {} {}", ids[v], q.w, q.i, q.j, q.k).unwrap();
        }
        std::fs::write(dir.path().join(format!("ours_{name}.txt")), text).unwrap();
        writeln!(timing, "{name} {secs} {} {}", edges.len(), res.iterations).unwrap();
    }
    std::fs::write(dir.path().join("ours_timing.txt"), timing).unwrap();

    let out = run_python(&py, &python_script("motion_averaging_anchor.py"), &[dir.path().to_str().unwrap(), "--json"]);
    let json: serde_json::Value =
        serde_json::from_str(out.lines().last().unwrap_or("")).unwrap_or_else(|e| panic!("{e}: {out}"));
    let results = json["results"].as_array().unwrap();
    for r in results {
        eprintln!(
            "{}: {} edges, {} registered, median {:.4}°, p90 {:.4}°, {:.3} s",
            r["method"],
            r["edges"],
            r["registered"],
            r["median_deg"].as_f64().unwrap(),
            r["p90_deg"].as_f64().unwrap(),
            r["seconds"].as_f64().unwrap()
        );
    }
    let colmap = results[0]["median_deg"].as_f64().unwrap();
    let ours = results[1]["median_deg"].as_f64().unwrap();
    assert_eq!(results[1]["registered"], 200);
    assert!(ours <= colmap, "ours {ours}° vs pycolmap {colmap}°");
    assert!(results[2]["median_deg"].as_f64().unwrap() < 0.2);
}
