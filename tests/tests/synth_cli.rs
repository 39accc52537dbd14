//! `gluemap synth` end to end: a scene folder is written, `gluemap eval` scores the GT model
//! against itself at AUC 100, and bad arguments exit 2 with a clear message.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gluemap_tests::repo_root;

/// The `gluemap` binary of this profile (built on demand).
fn gluemap() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe.parent().and_then(Path::parent).expect("target/<profile>").to_path_buf();
    let bin = profile_dir.join(format!("gluemap{}", std::env::consts::EXE_SUFFIX));
    static BUILD: std::sync::Once = std::sync::Once::new();
    BUILD.call_once(|| {
        let profile = profile_dir.file_name().and_then(|s| s.to_str()).unwrap_or("debug").to_string();
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(repo_root()).args(["build", "-q", "-p", "gluemap-cli", "--bin", "gluemap"]);
        if profile != "debug" {
            cmd.args(["--profile", &profile]);
        }
        assert!(cmd.status().expect("cargo build gluemap-cli").success(), "building the gluemap binary failed");
    });
    assert!(bin.exists(), "{} missing", bin.display());
    bin
}

fn run(args: &[&str]) -> Output {
    let out = Command::new(gluemap()).args(args).output().expect("run gluemap");
    eprintln!("gluemap {args:?} → {:?}\n{}", out.status.code(), String::from_utf8_lossy(&out.stderr));
    out
}

#[test]
fn synth_writes_a_scene_that_eval_scores_at_100() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("tt");
    let d = dir.to_str().unwrap();
    let out = run(&["synth", "--scene", "turntable", "--out", d, "--images", "4", "--size", "80x60", "--seed", "3"]);
    assert_eq!(out.status.code(), Some(0));
    for name in ["000000.png", "000003.png"] {
        assert!(dir.join("images").join(name).is_file());
        assert!(dir.join("masks").join(name).is_file());
        assert!(dir.join("depth").join(format!("{name}.npy")).is_file());
    }
    assert!(dir.join("gt/cameras.txt").is_file() && dir.join("gt/images.txt").is_file());
    let gt = dir.join("gt");
    let g = gt.to_str().unwrap();
    let out = run(&["eval", "--gt", g, "--model", g, "--json"]);
    assert_eq!(out.status.code(), Some(0));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for t in ["1", "3", "5"] {
        assert_eq!(report["auc"][t].as_f64(), Some(100.0), "{report}");
    }

    // A second run into the same folder is refused (exit 2) unless --overwrite.
    let out = run(&["synth", "--scene", "turntable", "--out", d, "--images", "4", "--size", "80x60"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--overwrite"));
    let out = run(&["synth", "--scene", "turntable", "--out", d, "--images", "2", "--size", "80x60", "--overwrite"]);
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
        let out = run(&all);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expect), "{args:?}: {err}");
    }
    assert!(!Path::new(d).exists(), "nothing is written on bad arguments");
}
