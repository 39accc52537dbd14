//! The hybrid path end to end: `gluemap --config` with the `synthetic` backend (stars with depth)
//! on the bundled turntable. The stars' depth becomes covisibility weights and virtual points in
//! the local stage, and virtual tracks in the augmented bundle adjustment; with exact stars the
//! virtual tracks agree with the SIFT model (a wrong star scale, frame or pixel convention would
//! put them pixels off and the filters would remove them, or they would pull the poses).

use std::path::{Path, PathBuf};

use gluemap_tests::run_gluemap;

fn turntable() -> PathBuf {
    gluemap_tests::repo_root().join("examples").join("turntable")
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn eval_auc1(gt: &Path, model: &Path) -> f64 {
    let out = run_gluemap(&["eval", "--gt", gt.to_str().unwrap(), "--model", model.to_str().unwrap(), "--json"]);
    assert_eq!(out.status.code(), Some(0), "eval failed");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v["auc"]["1"].as_f64().unwrap()
}

/// The analytic twin of the bundled turntable (`gluemap synth --scene turntable --images 24
/// --size 640x480 --seed 0`) as exact stars, depth ray-cast at 128 px to keep the tests short;
/// `tracks` is the `[tracks]` table. Returns the config file and the output folder.
fn exact_turntable_config(dir: &Path, tracks: &str) -> (PathBuf, PathBuf) {
    let out = dir.join("out");
    let cfg = dir.join("pipeline.toml");
    std::fs::write(
        &cfg,
        format!(
            "[run]\nimages = \"{}\"\nground_truth = \"{}\"\noutput = \"{}\"\nthreads = 2\nseed = 0\n\
             [local]\nbackend = \"synthetic\"\n[local.options]\npreset = \"exact\"\nkind = \"turntable\"\n\
             num_images = 24\nwidth = 640\nheight = 480\ndepth_max_side = 128\n\
             [tracks]\n{tracks}\n",
            turntable().join("images").display(),
            turntable().join("gt").display(),
            out.display()
        ),
    )
    .unwrap();
    (cfg, out)
}

#[test]
fn exact_stars_give_virtual_tracks_that_agree_with_the_sift_model() {
    let scene = turntable();
    let tmp = tempfile::tempdir().unwrap();
    // Every pair of the turntable has hundreds of SIFT matches, so `min_sift_support` is raised
    // to let every virtual track in.
    let (cfg, out) = exact_turntable_config(tmp.path(), "use = [\"sift\", \"virtual\"]\nmin_sift_support = 1000000");
    let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let report = json(&out.join("report.json"));
    // Every star had depth: its overlaps are the depth covisibility, and it has virtual points.
    let stars = report["local"]["stars"].as_u64().unwrap();
    assert_eq!(stars, 24, "{}", report["local"]);
    assert_eq!(report["local"]["depth_covisibility"].as_u64(), Some(stars));
    assert!(report["local"]["virtual_points"].as_u64().unwrap() >= 24 * 90, "{}", report["local"]);
    let v = &report["refinement"][0]["virtual_tracks"];
    let built = v["built_observations"].as_u64().unwrap();
    assert!(v["built"].as_u64().unwrap() >= 24 * 90, "{v}");
    // Exact stars and exact averaged poses: no observation is off the global rays, and the
    // refinement's filters keep nearly all of them.
    assert_eq!(v["angle_rejected_observations"].as_u64(), Some(0), "{v}");
    let kept = v["final_observations"].as_u64().unwrap();
    assert!(kept as f64 >= 0.95 * built as f64, "kept {kept} of {built}: {v}");
    let with_virtual = eval_auc1(&scene.join("gt"), &out.join("sparse"));

    // The same run with SIFT tracks only (the bundle-adjustment stage alone is redone).
    let o = run_gluemap(&["--config", cfg.to_str().unwrap(), "--set", "tracks.use=[\"sift\"]"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let report = json(&out.join("report.json"));
    assert_eq!(report["refinement"][0]["virtual_tracks"]["final"].as_u64(), Some(0));
    let stages = report["stages"].as_array().unwrap();
    assert!(stages.iter().any(|s| s["name"] == "local" && s["cached"] == true), "{report}");
    let sift_only = eval_auc1(&scene.join("gt"), &out.join("sparse"));
    // Measured: see the assertion message; exact virtual tracks must not cost accuracy.
    assert!(
        with_virtual > 90.0 && with_virtual >= sift_only - 1.0,
        "AUC@1 with virtual {with_virtual}, SIFT only {sift_only}"
    );

    // Deep tracks from the synthetic tracker (noise-free), snapped and merged with SIFT tracks.
    let o = run_gluemap(&[
        "--config",
        cfg.to_str().unwrap(),
        "--set",
        "tracks.use=[\"sift\",\"deep\"]",
        "--set",
        "local.tracker=synthetic",
        "--set",
        "local.tracker_options={noise_px = 0.0, outlier_fraction = 0.0, depth_max_side = 128}",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let report = json(&out.join("report.json"));
    let deep = &report["deep_tracks"];
    assert!(report["local"]["deep_tracks"].as_u64().unwrap() >= 24 * 200, "{}", report["local"]);
    assert!(deep["kept"].as_u64().unwrap() > 0 && deep["snapped"].as_u64().unwrap() > 0, "{deep}");
    assert!(deep["matches_added"].as_u64().unwrap() > 0, "{deep}");
    let with_deep = eval_auc1(&scene.join("gt"), &out.join("sparse"));
    assert!(with_deep >= sift_only - 1.0, "AUC@1 with deep tracks {with_deep}, SIFT only {sift_only}");

    // covisibility = backend keeps the backend's own overlaps.
    let o = run_gluemap(&["--config", cfg.to_str().unwrap(), "--set", "local.covisibility=backend"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(json(&out.join("report.json"))["local"]["depth_covisibility"].as_u64(), Some(0));
}

#[test]
fn unknown_track_kinds_and_a_run_without_sift_are_refused() {
    let scene = turntable();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("pipeline.toml");
    std::fs::write(
        &cfg,
        format!(
            "[run]\nimages = \"{}\"\noutput = \"{}\"\n",
            scene.join("images").display(),
            tmp.path().join("o").display()
        ),
    )
    .unwrap();
    for (set, needle) in [
        ("tracks.use=[\"sift\",\"lines\"]", "unknown track kind \"lines\""),
        ("tracks.use=[\"virtual\"]", "must include \"sift\""),
        ("local.covisibility=maybe", "covisibility = \"maybe\""),
        ("local.tracker=nosuch", "nosuch"),
        ("motion_averaging.min_overlap=2", "min_overlap"),
        ("tracks.virtual_global_fraction=1.5", "virtual_global_fraction"),
    ] {
        let o = run_gluemap(&["--config", cfg.to_str().unwrap(), "--set", set]);
        assert_eq!(o.status.code(), Some(2), "{set}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{set}: {err}");
    }
    assert!(!tmp.path().join("o").exists(), "a refused config writes nothing");
}

/// Two `[local]` / `[motion_averaging]` keys through `gluemap --config`: `covisibility_stride`
/// (non-centre depth rows on a sub-grid) changes the overlaps only a little, and the paper's
/// edge filter (`min_overlap`) drops low-overlap star edges but keeps the graph in one piece.
#[test]
fn covisibility_stride_and_the_overlap_filter_act_through_the_config() {
    let tmp = tempfile::tempdir().unwrap();
    let (cfg, out) = exact_turntable_config(tmp.path(), "use = [\"sift\"]");
    let overlaps = |out: &Path| -> Vec<f64> {
        gluemap_tests::cached_stars(out)
            .iter()
            .flat_map(|star| {
                star["members"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .skip(1)
                    .map(|m| m["overlap"].as_f64().unwrap())
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    let run = |sets: &[&str]| {
        let mut args = vec!["--config", cfg.to_str().unwrap()];
        for s in sets {
            args.extend(["--set", s]);
        }
        let o = run_gluemap(&args);
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
        json(&out.join("report.json"))
    };
    run(&["local.covisibility_stride=1"]);
    let full = overlaps(&out);
    let report = run(&["local.covisibility_stride=4"]);
    let strided = overlaps(&out);
    assert_eq!(full.len(), strided.len());
    let diff: Vec<f64> = full.iter().zip(&strided).map(|(a, b)| (a - b).abs()).collect();
    let mean = diff.iter().sum::<f64>() / diff.len() as f64;
    let max = diff.iter().cloned().fold(0.0, f64::max);
    eprintln!("covisibility stride 4 vs 1: {} overlaps, mean |difference| {mean:.4}, max {max:.4}", diff.len());
    assert!(diff.iter().any(|d| *d > 0.0), "stride 4 computed the same overlaps as stride 1");
    assert!(mean < 0.02, "stride 4 moves the overlaps by {mean} on average");
    assert_eq!(report["evaluation"]["registered"], 24, "{}", report["evaluation"]);

    // The filter at 0.5 drops star edges, keeps what connectivity needs: one model of 24.
    let report = run(&["local.covisibility_stride=4", "motion_averaging.min_overlap=0.5"]);
    let ma = &report["motion_averaging"];
    let f = &ma["overlap_filter"];
    eprintln!("overlap filter at 0.5: {f}");
    assert!(f["removed"].as_u64().unwrap() > 0, "{ma}");
    assert!(f["removed"].as_u64().unwrap() < f["edges"].as_u64().unwrap(), "{ma}");
    assert_eq!(ma["components"], serde_json::json!([24]), "{ma}");
    assert_eq!(report["evaluation"]["registered"], 24, "{}", report["evaluation"]);
    let stages = report["stages"].as_array().unwrap();
    assert!(stages.iter().any(|s| s["name"] == "local" && s["cached"] == true), "{report}");
}
