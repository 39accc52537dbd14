//! The `gluemap` binary end to end: outputs, exit codes (0 ok, 1 failure, 2 bad input) and
//! error messages that name the file and the problem.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn gluemap(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gluemap")).args(args).output().expect("run gluemap")
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn example(sub: &str) -> String {
    repo().join("examples/fountain-P11").join(sub).display().to_string()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[track_caller]
fn assert_code(o: &Output, code: i32) {
    assert_eq!(o.status.code(), Some(code), "stdout:\n{}\nstderr:\n{}", stdout(o), stderr(o));
}

#[test]
fn eval_json_has_the_documented_shape() {
    let o = gluemap(&["eval", "--gt", &example("gt"), "--model", &example("colmap-incremental"), "--json"]);
    assert_code(&o, 0);
    let text = stdout(&o);
    assert!(text.starts_with("{\"registered\":11,\"total\":11,\"auc\":{\"1\":"), "{text}");
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(v["protocol"], "colmap");
    // The committed model's scores, pinned (COLMAP's incremental mapper on fountain-P11; the
    // protocol itself is checked against an independent numpy implementation in
    // tests/tests/eval_protocols.rs).
    for (t, expected) in [("1", 65.62975935158224), ("3", 88.54325311719408), ("5", 93.12595187031643)] {
        let auc = v["auc"][t].as_f64().unwrap();
        assert!((auc - expected).abs() < 1e-6, "COLMAP on fountain-P11: AUC@{t} {auc}, committed value {expected}");
    }
    assert_eq!(v["n_pairs"].as_u64(), Some(55));

    let o = gluemap(&["eval", "--gt", &example("gt"), "--model", &example("gt"), "--json", "--thresholds", "1,2.5"]);
    assert_code(&o, 0);
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(v["auc"]["1"].as_f64().unwrap(), 100.0);
    assert_eq!(v["auc"]["2.5"].as_f64().unwrap(), 100.0);

    let o = gluemap(&["eval", "--gt", &example("gt"), "--model", &example("gt")]);
    assert_code(&o, 0);
    assert!(stdout(&o).contains("11/11 images registered"), "{}", stdout(&o));
}

#[test]
fn bad_paths_and_options_exit_2_naming_the_problem() {
    let o = gluemap(&["eval", "--gt", "/nonexistent/gt", "--model", &example("gt")]);
    assert_code(&o, 2);
    assert!(stderr(&o).contains("/nonexistent/gt"), "{}", stderr(&o));
    let o = gluemap(&["eval", "--gt", &example("gt"), "--model", &example("gt"), "--protocol", "nope"]);
    assert_code(&o, 2);
    let o = gluemap(&["eval", "--gt", &example("gt"), "--model", &example("gt"), "--thresholds", "-1"]);
    assert_code(&o, 2);
    let o = gluemap(&["model", "info"]);
    assert_code(&o, 2);
    let o = gluemap(&[]);
    assert_code(&o, 2);
    let o = gluemap(&["db", "info", "--database", "/nonexistent.db"]);
    assert_code(&o, 2);
    let dir = tempfile::tempdir().unwrap();
    let not_db = dir.path().join("not.db");
    std::fs::write(&not_db, "hello, I am not a database").unwrap();
    let o = gluemap(&["db", "info", "--database", not_db.to_str().unwrap()]);
    assert_code(&o, 2);
    assert!(stderr(&o).contains("not.db"), "{}", stderr(&o));
}

#[test]
fn corrupt_model_exits_2_and_convert_never_touches_the_input() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model");
    let o = gluemap(&[
        "model",
        "convert",
        "--input",
        &example("colmap-incremental"),
        "--output",
        model.to_str().unwrap(),
        "--format",
        "bin",
    ]);
    assert_code(&o, 0);
    let points = model.join("points3D.bin");
    let bytes = std::fs::read(&points).unwrap();
    std::fs::write(&points, &bytes[..bytes.len() / 2]).unwrap();
    let out = dir.path().join("out");
    let o = gluemap(&[
        "model",
        "convert",
        "--input",
        model.to_str().unwrap(),
        "--output",
        out.to_str().unwrap(),
        "--format",
        "txt",
    ]);
    assert_code(&o, 2);
    assert!(stderr(&o).contains("points3D.bin"), "{}", stderr(&o));
    assert!(!out.exists(), "a failed conversion wrote output");
    assert_eq!(std::fs::read(&points).unwrap().len(), bytes.len() / 2, "input modified");
}

#[test]
fn convert_roundtrip_info_and_ply() {
    let dir = tempfile::tempdir().unwrap();
    let txt = dir.path().join("txt");
    let bin = dir.path().join("bin");
    assert_code(
        &gluemap(&[
            "model",
            "convert",
            "--input",
            &example("colmap-incremental"),
            "--output",
            txt.to_str().unwrap(),
            "--format",
            "txt",
        ]),
        0,
    );
    assert!(txt.join("points3D.txt").exists() && txt.join("frames.txt").exists());
    assert_code(
        &gluemap(&[
            "model",
            "convert",
            "--input",
            txt.to_str().unwrap(),
            "--output",
            bin.to_str().unwrap(),
            "--format",
            "bin",
        ]),
        0,
    );
    // pycolmap writes images in hash-map order, we write them by id: compare our bin -> bin
    // with our bin -> txt -> bin byte for byte (the text path must lose nothing).
    let direct = dir.path().join("direct");
    assert_code(
        &gluemap(&[
            "model",
            "convert",
            "--input",
            &example("colmap-incremental"),
            "--output",
            direct.to_str().unwrap(),
            "--format",
            "bin",
        ]),
        0,
    );
    for f in ["cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin"] {
        let a = std::fs::read(direct.join(f)).unwrap();
        let b = std::fs::read(bin.join(f)).unwrap();
        assert!(a == b, "{f} differs after bin -> txt -> bin");
    }
    let o = gluemap(&["model", "info", "--input", bin.to_str().unwrap()]);
    assert_code(&o, 0);
    assert!(stdout(&o).contains("images: 11 (11 registered)"), "{}", stdout(&o));
    let ply = dir.path().join("points.ply");
    let o = gluemap(&["model", "export-ply", "--input", bin.to_str().unwrap(), "--output", ply.to_str().unwrap()]);
    assert_code(&o, 0);
    let head = std::fs::read(&ply).unwrap();
    assert!(head.starts_with(b"ply\n"));
    let o = gluemap(&["model", "compare", "--reference", &example("gt"), "--input", bin.to_str().unwrap(), "--json"]);
    assert_code(&o, 0);
    assert!(stdout(&o).contains("\"registered\":11"));
}

#[test]
fn config_errors_name_file_and_line_and_empty_input_fails_plainly() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("pipeline.toml");
    std::fs::write(&cfg, "[run]\nimages = \"imgs\"\noutput = \"out\"\n[local]\nbackend = \"pi3\"\nbackbone = 2\n")
        .unwrap();
    let o = gluemap(&["--config", cfg.to_str().unwrap()]);
    assert_code(&o, 2);
    let err = stderr(&o);
    assert!(err.contains("pipeline.toml:6:") && err.contains("backbone"), "{err}");

    std::fs::create_dir(dir.path().join("imgs")).unwrap();
    std::fs::write(&cfg, "[run]\nimages = \"imgs\"\noutput = \"out\"\n").unwrap();
    let o = gluemap(&["--config", cfg.to_str().unwrap()]);
    assert_code(&o, 2);
    assert!(stderr(&o).contains("no JPEG/PNG/TIFF images found"), "{}", stderr(&o));
    assert!(!dir.path().join("out").exists(), "a run that cannot happen wrote output");

    let o = gluemap(&["--config", cfg.to_str().unwrap(), "--set", "bundle_adjustment.loss=nope"]);
    assert_code(&o, 2);
    let o = gluemap(&["--config", cfg.to_str().unwrap(), "--set", "bundle_adjustment.nokey=1"]);
    assert_code(&o, 2);
    assert!(stderr(&o).contains("nokey"), "{}", stderr(&o));

    let o = gluemap(&["config", "--print-defaults"]);
    assert_code(&o, 0);
    let printed = dir.path().join("defaults.toml");
    std::fs::write(&printed, stdout(&o)).unwrap();
    assert_code(&gluemap(&["config", "--check", printed.to_str().unwrap()]), 0);
}

#[test]
fn plugins_list_shows_builtins() {
    let o = gluemap(&["plugins", "list"]);
    assert_code(&o, 0);
    let out = stdout(&o);
    for name in ["trivial", "huber", "cauchy", "soft_l1", "arctan", "tukey"] {
        assert!(out.contains(name), "{out}");
    }
    let o = gluemap(&["plugins", "list", "--load", "/nonexistent/libp.so"]);
    assert_code(&o, 2);
}

#[test]
fn version_names_the_commit_and_completions_cover_the_subcommands() {
    let o = gluemap(&["--version"]);
    assert_code(&o, 0);
    let v = stdout(&o);
    assert!(v.starts_with("gluemap 0.") && v.contains("(git "), "{v}");
    for shell in ["bash", "zsh", "fish"] {
        let o = gluemap(&["completions", shell]);
        assert_code(&o, 0);
        let script = stdout(&o);
        for sub in ["bundle-adjust", "merge-stars", "completions"] {
            assert!(script.contains(sub), "{shell} completion lacks {sub}");
        }
    }
    let o = gluemap(&["completions", "tcsh-or-so"]);
    assert_code(&o, 2);
    // Global flags before a subcommand; the pipeline's options with one are refused.
    assert_code(&gluemap(&["-v", "model", "info", "--input", &example("gt")]), 0);
    let o = gluemap(&["--config", "x.toml", "model", "info", "--input", &example("gt")]);
    assert_code(&o, 2);
    assert!(stderr(&o).contains("cannot be combined with a subcommand"), "{}", stderr(&o));
}

#[test]
fn log_json_writes_one_json_object_per_line() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m").display().to_string();
    let o =
        gluemap(&["--log-json", "model", "convert", "--input", &example("gt"), "--output", &out, "--format", "txt"]);
    assert_code(&o, 0);
    let err = stderr(&o);
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(!lines.is_empty(), "no log lines");
    for line in lines {
        let v: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"));
        assert!(v["level"].is_string() && v["timestamp"].is_string(), "{line}");
    }
}
