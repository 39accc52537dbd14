//! The Python bridge (plugins/python-bridge, a `.so` local reconstructor that embeds Python)
//! end to end: the pipeline with the `standin-gt` adapter through the bridge and with the
//! built-in `synthetic` backend fed the same ground truth (exact, scale 1) produce the same
//! stars and the same final poses and AUC (to float precision: the poses are composed in numpy
//! on one side and nalgebra on the other); a Python exception in a star becomes that star's
//! failure with its traceback; a bad adapter or scene stops the run before any work (exit 2).

use std::path::{Path, PathBuf};
use std::process::Command;

use gluemap_interop::model::read_components;
use gluemap_tests::{repo_root, require_pycolmap, run_gluemap};

/// `libgluemap_python_bridge.so` of the calling test's profile: the one `cargo test
/// --workspace` built (in `deps/`), else built here once (`cargo test -p
/// gluemap-tests` alone does not build other packages' libraries).
fn bridge() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe.parent().and_then(Path::parent).expect("target/<profile>").to_path_buf();
    // `cargo test --workspace` leaves the workspace's cdylibs in deps/; `cargo build` in the profile folder.
    let file = "libgluemap_python_bridge.so";
    let find = || [profile_dir.join("deps").join(file), profile_dir.join(file)].into_iter().find(|p| p.exists());
    static BUILD: std::sync::Once = std::sync::Once::new();
    BUILD.call_once(|| {
        if find().is_some() {
            return;
        }
        let profile = profile_dir.file_name().and_then(|s| s.to_str()).unwrap_or("debug").to_string();
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(repo_root()).args(["build", "-q", "-p", "gluemap-python-bridge"]);
        if profile != "debug" {
            cmd.args(["--profile", &profile]);
        }
        assert!(cmd.status().expect("cargo build").success(), "building the Python bridge failed");
    });
    find().unwrap_or_else(|| panic!("{file} missing in {}", profile_dir.display()))
}

fn config(dir: &Path, name: &str, local: &str, extra: &str) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    let text = format!(
        "[run]\nimages = \"scene/images\"\noutput = \"out_{name}\"\nground_truth = \"scene/gt\"\nseed = 2\nthreads = 2\n{extra}\n[local]\n{local}\n"
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn stars(out: &Path) -> Vec<serde_json::Value> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(out.join("cache/local/stars"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    files.sort();
    files.iter().map(|p| serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()).collect()
}

fn report(out: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap()
}

#[test]
fn standin_through_the_bridge_matches_the_synthetic_backend() {
    // The embedded interpreter imports numpy from the project's venv (the one .ci/run makes).
    let Some(python) = require_pycolmap("standin_through_the_bridge_matches_the_synthetic_backend") else { return };
    let so = bridge();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let scene = d.join("scene");
    let o = run_gluemap(&[
        "-q",
        "synth",
        "--scene",
        "turntable",
        "--images",
        "16",
        "--size",
        "400x300",
        "--seed",
        "1",
        "--out",
        scene.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0));
    let plugins = format!("[plugins]\nload = [\"{}\"]", so.display());
    let bridge_local = |extra: &str| {
        format!(
            "backend = \"python\"\n[local.options]\nadapter = \"standin-gt\"\nscene = \"scene\"\npython_executable = \"{}\"\n{extra}",
            python.display()
        )
    };
    let syn = config(
        d,
        "syn",
        "backend = \"synthetic\"\n[local.options]\npreset = \"exact\"\nscale_range = [1.0, 1.0]\nscene = \"scene\"",
        "",
    );
    let py = config(d, "py", &bridge_local(""), &plugins);
    for cfg in [&syn, &py] {
        let o = run_gluemap(&["-q", "--config", cfg.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    }
    // The same stars: poses (rotation up to the quaternion's sign), focal lengths, the overlaps
    // and virtual points computed from the transferred depth.
    let (a, b) = (stars(&d.join("out_syn")), stars(&d.join("out_py")));
    assert_eq!(a.len(), b.len());
    assert!(a.len() >= 12, "{} stars", a.len());
    let num =
        |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
    for (sa, sb) in a.iter().zip(&b) {
        assert_eq!(sa["star"], sb["star"]);
        for (ma, mb) in sa["members"].as_array().unwrap().iter().zip(sb["members"].as_array().unwrap()) {
            assert_eq!(ma["image_id"], mb["image_id"]);
            let (qa, qb) = (num(&ma["q_wxyz"]), num(&mb["q_wxyz"]));
            let dot: f64 = qa.iter().zip(&qb).map(|(x, y)| x * y).sum();
            assert!(1.0 - dot.abs() < 1e-12, "rotation of {} differs: {qa:?} vs {qb:?}", ma["image_id"]);
            for (x, y) in num(&ma["t"]).iter().zip(num(&mb["t"])) {
                assert!((x - y).abs() < 1e-12, "translation of {}", ma["image_id"]);
            }
            assert_eq!(ma["focal_length"], mb["focal_length"]);
            assert_eq!(ma["overlap"], mb["overlap"], "overlap from the depth of {}", ma["image_id"]);
        }
        assert_eq!(sa["virtual_points"], sb["virtual_points"]);
    }
    // The same final models and accuracy.
    let (ma, mb) =
        (read_components(&d.join("out_syn/sparse")).unwrap(), read_components(&d.join("out_py/sparse")).unwrap());
    assert_eq!(ma.len(), mb.len());
    for (x, y) in ma.iter().zip(&mb) {
        assert_eq!(x.registered_image_ids(), y.registered_image_ids());
        for id in x.registered_image_ids() {
            let (p, q) = (x.cam_from_world(id).unwrap(), y.cam_from_world(id).unwrap());
            assert!((p.matrix3x4() - q.matrix3x4()).abs().max() < 1e-9, "pose of image {id}");
        }
    }
    let (ra, rb) = (report(&d.join("out_syn")), report(&d.join("out_py")));
    for t in ["1", "3", "5"] {
        let (x, y) = (ra["evaluation"]["auc"][t].as_f64().unwrap(), rb["evaluation"]["auc"][t].as_f64().unwrap());
        assert!((x - y).abs() < 1e-9, "AUC@{t}: {x} vs {y}");
    }
    assert_eq!(ra["evaluation"]["registered"], 16, "{}", ra["evaluation"]);

    // A Python exception inside a star (a missing depth file) is that star's failure, with the
    // traceback, and the run goes on; the host does not crash.
    let victim = scene.join("depth/000003.png.npy");
    std::fs::rename(&victim, d.join("moved.npy")).unwrap();
    let py2 = config(d, "py2", &bridge_local(""), &plugins);
    let o = run_gluemap(&["-q", "--config", py2.to_str().unwrap()]);
    let failed = report(&d.join("out_py2"))["failed_stars"].to_string();
    assert!(
        failed.contains("FileNotFoundError") && failed.contains("Traceback") && failed.contains("standin.py"),
        "{failed}"
    );
    assert!(o.status.code() == Some(0) || o.status.code() == Some(1), "no crash: {:?}", o.status);
    std::fs::rename(d.join("moved.npy"), &victim).unwrap();

    // An unknown adapter and a missing scene stop the run before any work (exit 2).
    for (name, local, needle) in [
        ("bad_adapter", bridge_local("").replace("standin-gt", "nope"), "known adapters: standin-gt"),
        ("bad_scene", bridge_local("").replace("scene = \"scene\"", "scene = \"missing\""), "no ground-truth model"),
    ] {
        let cfg = config(d, name, &local, &plugins);
        let o = run_gluemap(&["-q", "--config", cfg.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(needle), "{err}");
        assert!(!d.join(format!("out_{name}")).exists(), "nothing written for {name}");
    }
}
