//! `gluemap synth` end to end: a scene folder is written, `gluemap eval` scores the GT model
//! against itself at AUC 100, and bad arguments exit 2 with a clear message.

use std::path::Path;

use gluemap_tests::run_gluemap;

#[test]
fn synth_writes_a_scene_that_eval_scores_at_100() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("tt");
    let d = dir.to_str().unwrap();
    let out =
        run_gluemap(&["synth", "--scene", "turntable", "--out", d, "--images", "4", "--size", "80x60", "--seed", "3"]);
    assert_eq!(out.status.code(), Some(0));
    for name in ["000000.png", "000003.png"] {
        assert!(dir.join("images").join(name).is_file());
        assert!(dir.join("masks").join(name).is_file());
        assert!(dir.join("depth").join(format!("{name}.npy")).is_file());
    }
    assert!(dir.join("gt/cameras.txt").is_file() && dir.join("gt/images.txt").is_file());
    let gt = dir.join("gt");
    let g = gt.to_str().unwrap();
    let out = run_gluemap(&["eval", "--gt", g, "--model", g, "--json"]);
    assert_eq!(out.status.code(), Some(0));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for t in ["1", "3", "5"] {
        assert_eq!(report["auc"][t].as_f64(), Some(100.0), "{report}");
    }

    // A second run into the same folder is refused (exit 2) unless --overwrite.
    let out = run_gluemap(&["synth", "--scene", "turntable", "--out", d, "--images", "4", "--size", "80x60"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--overwrite"));
    let out =
        run_gluemap(&["synth", "--scene", "turntable", "--out", d, "--images", "2", "--size", "80x60", "--overwrite"]);
    assert_eq!(out.status.code(), Some(0));
    assert!(!dir.join("images/000003.png").exists(), "stale images of the previous run remain");
}

#[test]
fn bad_arguments_exit_2_with_a_message() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("x");
    let d = d.to_str().unwrap();
    let cases: [(&[&str], &str); 6] = [
        (&["--scene", "castle"], "unknown scene kind 'castle'"),
        (&["--scene", "room", "--size", "640"], "--size '640'"),
        (&["--scene", "room", "--images", "0"], "num_images"),
        (&["--scene", "room", "--camera-model", "FOO"], "FOO"),
        (&["--scene", "room", "--camera-model", "OPENCV_FISHEYE"], "camera_model"),
        (&["--scene", "room", "--noise=-1"], "noise_sigma"),
    ];
    for (args, expect) in cases {
        let mut all = vec!["synth", "--out", d];
        all.extend_from_slice(args);
        let out = run_gluemap(&all);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expect), "{args:?}: {err}");
    }
    assert!(!Path::new(d).exists(), "nothing is written on bad arguments");
}
