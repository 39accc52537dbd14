//! The Python bridge (plugins/python-bridge, a `.so` local reconstructor that embeds Python)
//! end to end: the pipeline with the `standin-gt` adapter through the bridge and with the
//! built-in `synthetic` backend fed the same ground truth (exact, scale 1) produce the same
//! stars and the same final poses and AUC (to float precision: the poses are composed in numpy
//! on one side and nalgebra on the other); a Python exception in a star becomes that star's
//! failure with its traceback; a bad adapter or scene stops the run before any work (exit 2).
//!
//! The π³ adapter's conversion code (resize to 518 px, focal and shift from the point map,
//! poses from camera-to-world, depth back on the original image) driven by the stand-in π³
//! network gives the synthetic backend's result to float32 precision, and so do the VGGT
//! (pose encoding) and MapAnything (per-view camera-to-world) adapters with theirs; a star that runs out of
//! memory is split in two and joined (same result), or fails naming the star; the real π³
//! without PyTorch stops the run at validation (exit 2). `[local] executor = "ray"` on a local Ray
//! instance writes the same star cache as a local run, and either resumes the other's.

use std::path::{Path, PathBuf};
use std::process::Command;

use gluemap_interop::model::read_components;
use gluemap_tests::{repo_root, require_pycolmap, run_gluemap, under_ci};

/// A workspace cdylib (`lib<name>.so`) of the calling test's profile: the one `cargo test
/// --workspace` built (in `deps/`), else built here once (`cargo test -p gluemap-tests` alone
/// does not build other packages' libraries).
fn plugin_library(file: &str, package: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe.parent().and_then(Path::parent).expect("target/<profile>").to_path_buf();
    // `cargo test --workspace` leaves the workspace's cdylibs in deps/; `cargo build` in the profile folder.
    let find = || [profile_dir.join("deps").join(file), profile_dir.join(file)].into_iter().find(|p| p.exists());
    static BUILD: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _once = BUILD.lock().unwrap_or_else(|e| e.into_inner());
    if find().is_none() {
        let profile = profile_dir.file_name().and_then(|s| s.to_str()).unwrap_or("debug").to_string();
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(repo_root()).args(["build", "-q", "-p", package]);
        if profile != "debug" {
            cmd.args(["--profile", &profile]);
        }
        assert!(cmd.status().expect("cargo build").success(), "building {package} failed");
    }
    find().unwrap_or_else(|| panic!("{file} missing in {}", profile_dir.display()))
}

/// `libgluemap_python_bridge.so`, the local-reconstructor bridge.
fn bridge() -> PathBuf {
    plugin_library("libgluemap_python_bridge.so", "gluemap-python-bridge")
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
    gluemap_tests::cached_stars(out)
}

/// `gluemap synth --scene turntable` into `<dir>/scene`.
fn synth_turntable(dir: &Path, images: usize, size: &str) -> PathBuf {
    let scene = dir.join("scene");
    let n = images.to_string();
    let args = ["-q", "synth", "--scene", "turntable", "--images", &n, "--size", size, "--seed", "1", "--out"];
    let o = run_gluemap(&[&args[..], &[scene.to_str().unwrap()]].concat());
    assert_eq!(o.status.code(), Some(0));
    scene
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
    let scene = synth_turntable(d, 16, "400x300");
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
        ("bad_adapter", bridge_local("").replace("standin-gt", "nope"), "known adapters: mapanything, pi3, standin-gt"),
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

/// Star members (its image ids as JSON) as (image id, rotation wxyz, translation, focal length, overlap), and the
/// virtual-point count, of each star of a run.
type StarSummary = (String, Vec<(u64, [f64; 4], [f64; 3], f64, f64)>, usize);

fn star_summaries(out: &Path) -> Vec<StarSummary> {
    let num =
        |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
    stars(out)
        .iter()
        .map(|s| {
            let members = s["members"]
                .as_array()
                .unwrap()
                .iter()
                .map(|m| {
                    let (q, t) = (num(&m["q_wxyz"]), num(&m["t"]));
                    (
                        m["image_id"].as_u64().unwrap(),
                        [q[0], q[1], q[2], q[3]],
                        [t[0], t[1], t[2]],
                        m["focal_length"].as_f64().unwrap(),
                        m["overlap"].as_f64().unwrap(),
                    )
                })
                .collect();
            (s["star"].to_string(), members, s["virtual_points"].as_array().map_or(0, |v| v.len()))
        })
        .collect()
}

/// The two runs' stars agree to float32 precision (π³ works in float32).
fn assert_same_stars_f32(a: &[StarSummary], b: &[StarSummary]) {
    assert_eq!(a.len(), b.len());
    for ((sa, ma, va), (sb, mb, vb)) in a.iter().zip(b) {
        assert_eq!(sa, sb);
        assert_eq!(ma.len(), mb.len(), "members of star {sa}");
        assert_eq!(va, vb, "virtual points of star {sa}");
        for (x, y) in ma.iter().zip(mb) {
            assert_eq!(x.0, y.0);
            let dot: f64 = x.1.iter().zip(&y.1).map(|(p, q)| p * q).sum();
            assert!(1.0 - dot.abs() < 1e-12, "rotation of {} in star {sa}: {:?} vs {:?}", x.0, x.1, y.1);
            for (p, q) in x.2.iter().zip(&y.2) {
                assert!((p - q).abs() < 1e-5, "translation of {} in star {sa}: {:?} vs {:?}", x.0, x.2, y.2);
            }
            assert!((x.3 - y.3).abs() < 1e-6 * x.3, "focal of {} in star {sa}: {} vs {}", x.0, x.3, y.3);
            assert!((x.4 - y.4).abs() < 1e-3, "overlap of {} in star {sa}: {} vs {}", x.0, x.4, y.4);
        }
    }
}

fn assert_same_models_f32(a: &Path, b: &Path) {
    let (ma, mb) = (read_components(&a.join("sparse")).unwrap(), read_components(&b.join("sparse")).unwrap());
    assert_eq!(ma.len(), mb.len());
    for (x, y) in ma.iter().zip(&mb) {
        assert_eq!(x.registered_image_ids(), y.registered_image_ids());
        for id in x.registered_image_ids() {
            let (p, q) = (x.cam_from_world(id).unwrap(), y.cam_from_world(id).unwrap());
            let d = (p.matrix3x4() - q.matrix3x4()).abs().max();
            assert!(d < 1e-5, "pose of image {id} differs by {d}");
        }
    }
    let (ra, rb) = (report(a), report(b));
    for t in ["1", "3", "5"] {
        let (x, y) = (ra["evaluation"]["auc"][t].as_f64().unwrap(), rb["evaluation"]["auc"][t].as_f64().unwrap());
        assert!((x - y).abs() < 1e-3, "AUC@{t}: {x} vs {y}");
    }
}

#[test]
fn pi3_adapter_with_the_standin_network_matches_the_synthetic_backend() {
    let Some(python) = require_pycolmap("pi3_adapter_with_the_standin_network_matches_the_synthetic_backend") else {
        return;
    };
    let so = bridge();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // 777 × 588 → π³'s 518 × 392 input (a 1.5× downscale), the synthetic backend's depth grid
    // the same size: the depth maps, too, must agree.
    synth_turntable(d, 12, "777x588");
    let plugins = format!("[plugins]\nload = [\"{}\"]", so.display());
    let pi3 = |adapter: &str, extra: &str| {
        format!(
            "backend = \"python\"\n[local.options]\nadapter = \"{adapter}\"\nscene = \"scene\"\npython_executable = \"{}\"\n{extra}",
            python.display()
        )
    };
    let syn = config(
        d,
        "syn",
        "backend = \"synthetic\"\n[local.options]\npreset = \"exact\"\nscale_range = [1.0, 1.0]\nscene = \"scene\"",
        "",
    );
    let py = config(d, "py", &pi3("standin-pi3", ""), &plugins);
    // The VGGT and MapAnything adapters' conversions (pose encoding, camera-to-world views).
    let vggt = config(d, "vggt", &pi3("standin-vggt", ""), &plugins);
    let mapanything = config(d, "mapanything", &pi3("standin-mapanything", ""), &plugins);
    // Out of memory above 4 frames: the 5–7-image stars run as two halves and are joined.
    let split = config(d, "split", &pi3("standin-pi3", "oom_above = 4"), &plugins);
    for cfg in [&syn, &py, &vggt, &mapanything, &split] {
        let o = run_gluemap(&["-q", "--config", cfg.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let a = star_summaries(&d.join("out_syn"));
    assert!(a.len() >= 10, "{} stars", a.len());
    assert!(a.iter().any(|s| s.1.len() > 4), "no star large enough to be split");
    for run in ["py", "vggt", "mapanything", "split"] {
        let out = d.join(format!("out_{run}"));
        assert_same_stars_f32(&a, &star_summaries(&out));
        assert_same_models_f32(&d.join("out_syn"), &out);
        assert_eq!(report(&out)["evaluation"]["registered"], 12, "{run}");
    }

    // Out of memory on the halves too: the star fails with a message naming it; no crash.
    let fail = config(d, "oom", &pi3("standin-pi3", "oom_above = 3"), &plugins);
    let o = run_gluemap(&["-q", "--config", fail.to_str().unwrap()]);
    assert!(o.status.code() == Some(0) || o.status.code() == Some(1), "no crash: {:?}", o.status);
    let failed = report(&d.join("out_oom"))["failed_stars"].to_string();
    assert!(failed.contains("StarOutOfMemory") && failed.contains("again on a half of 4 images"), "{failed}");
    assert!(failed.contains("star of image ") && failed.contains(".png)"), "names the star: {failed}");

    // The real π³ where PyTorch is missing: exit 2 at validation, nothing written.
    let real =
        config(d, "real", &pi3("pi3", "weights = \"pi3.safetensors\"").replace("scene = \"scene\"\n", ""), &plugins);
    let o = run_gluemap(&["-q", "--config", real.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    if err.contains("cannot import torch") {
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains("BackendUnavailable") && err.contains("install PyTorch"), "{err}");
        assert!(!d.join("out_real").exists());
    } else {
        // With PyTorch installed the missing checkpoint (or the missing pi3 package) stops it.
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains("pi3.safetensors do not exist") || err.contains("cannot import pi3"), "{err}");
    }
}

#[test]
fn doctor_reports_the_bridge_and_whether_each_adapter_can_run() {
    let Some(python) = require_pycolmap("doctor_reports_the_bridge_and_whether_each_adapter_can_run") else { return };
    let so = bridge();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config(
        tmp.path(),
        "doctor",
        &format!(
            "backend = \"python\"\n[local.options]\nadapter = \"pi3\"\nweights = \"missing/pi3.safetensors\"\npython_executable = \"{}\"",
            python.display()
        ),
        &format!("[plugins]\nload = [\"{}\"]", so.display()),
    );
    let o = run_gluemap(&["doctor", "--config", cfg.to_str().unwrap(), "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // Every slot's plugins, the loaded bridge among them, and the libpython it embeds.
    let slots: Vec<&str> = r["plugins"].as_array().unwrap().iter().map(|p| p["slot"].as_str().unwrap()).collect();
    for slot in ["feature-extractor", "retriever", "pair-scorer", "local-reconstructor", "tracker", "robust-loss"] {
        assert!(slots.contains(&slot), "{slot} missing: {slots:?}");
    }
    assert_eq!(r["bridge"]["path"].as_str().unwrap(), so.to_str().unwrap());
    assert!(r["bridge"]["embeds"].as_str().unwrap().starts_with("libpython3."), "{}", r["bridge"]);
    assert_eq!(r["python"]["chosen_by"], "[local.options] python_executable");
    let adapters = r["python"]["report"]["adapters"].as_array().unwrap();
    let find =
        |name: &str| adapters.iter().find(|a| a["adapter"] == name).unwrap_or_else(|| panic!("{name}: {adapters:?}"));
    assert_eq!(find("standin-pi3")["usable"], true);
    let pi3 = find("pi3");
    assert_eq!(pi3["usable"], false, "no weights here: {pi3}");
    let reasons = pi3["reasons"].to_string();
    assert!(reasons.contains("missing/pi3.safetensors do not exist"), "the config's weights are checked: {reasons}");
    // In words too; and an interpreter that cannot run is a finding, not a crash.
    let o = run_gluemap(&["doctor", "--config", cfg.to_str().unwrap(), "--python", "/nonexistent/python3"]);
    assert_eq!(o.status.code(), Some(0));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("python bridge:") && text.contains("not usable: cannot run /nonexistent/python3"), "{text}");
    // A config that cannot be read: exit 2.
    let o = run_gluemap(&["doctor", "--config", tmp.path().join("none.toml").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
}

/// Every star file of a run's local-stage cache (name → bytes).
fn star_files(out: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(out.join("cache/local/stars"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
        .collect();
    files.sort();
    files
}

/// Running Ray processes (its raylet, GCS server and `ray::` workers and agents).
fn ray_processes() -> usize {
    let out = Command::new("ps").args(["-eo", "args"]).output().expect("ps");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| l.starts_with("ray::") || l.contains("/raylet") || l.contains("gcs_server"))
        .count()
}

#[test]
fn ray_executor_writes_the_cache_a_local_run_writes_and_either_resumes_the_other() {
    let test = "ray_executor_writes_the_cache_a_local_run_writes_and_either_resumes_the_other";
    let Some(python) = require_pycolmap(test) else { return };
    // Ray comes from PyPI into the project's venv (.ci/run installs it).
    let has_ray = Command::new(&python).args(["-c", "import ray"]).status().is_ok_and(|s| s.success());
    if !has_ray {
        if under_ci() {
            panic!(
                "{test}: ray is required under CI (.ci/run installs it into .venv) but {} cannot import it",
                python.display()
            );
        }
        eprintln!("SKIPPED {test}: {} cannot import ray (pip install ray, or run .ci/run once)", python.display());
        return;
    }
    let ray_before = ray_processes();
    let so = bridge();
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    synth_turntable(d, 12, "777x588");
    let plugins = format!("[plugins]\nload = [\"{}\"]", so.display());
    let local = |executor: &str| {
        format!(
            "backend = \"python\"\n{executor}\n[local.options]\nadapter = \"standin-pi3\"\nscene = \"scene\"\npython_executable = \"{}\"",
            python.display()
        )
    };
    // A local Ray instance started by the bridge, CPU actors (no GPU here).
    let ray = "executor = \"ray\"\nray_gpus_per_star = 0.0\nray_workers = 2";
    let on_ray = config(d, "ray", &local(ray), &plugins);
    let here = config(d, "here", &local(""), &plugins);
    for cfg in [&on_ray, &here] {
        let o = run_gluemap(&["-q", "--config", cfg.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (r, h) = (d.join("out_ray"), d.join("out_here"));
    let files = star_files(&r);
    assert!(files.len() >= 10, "{} stars", files.len());
    assert_eq!(files, star_files(&h), "the same stars on Ray and here give identical caches");
    let manifest = |out: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(out.join("cache/local/manifest.json")).unwrap()).unwrap()
    };
    assert_eq!(manifest(&r)["key"], manifest(&h)["key"], "the executor is not part of the stage's cache key");

    // An interrupted run (stage not complete, half of its stars missing) resumes on the other
    // executor: only the missing stars are computed, and the cache ends up the same.
    for (out, other) in [(&r, &here), (&h, &on_ray)] {
        let mut m = manifest(out);
        m["complete"] = serde_json::Value::Bool(false);
        std::fs::write(out.join("cache/local/manifest.json"), serde_json::to_vec(&m).unwrap()).unwrap();
        for (name, _) in files.iter().step_by(2) {
            std::fs::remove_file(out.join("cache/local/stars").join(name)).unwrap();
        }
        let text = std::fs::read_to_string(other).unwrap().replace(
            &format!("output = \"out_{}\"", other.file_stem().unwrap().to_string_lossy()),
            &format!("output = \"{}\"", out.file_name().unwrap().to_string_lossy()),
        );
        let resume = d.join(format!("resume_{}.toml", out.file_name().unwrap().to_string_lossy()));
        std::fs::write(&resume, text).unwrap();
        let o = Command::new(gluemap_tests::gluemap_binary())
            .args(["-q", "--config", resume.to_str().unwrap()])
            .env("GLUEMAP_BRIDGE_TIMING", "1")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(0), "{err}");
        let computed = err.lines().filter(|l| l.starts_with("python bridge standin-pi3: star of")).count();
        assert_eq!(computed, files.len().div_ceil(2), "only the missing stars are computed: {err}");
        assert_eq!(star_files(out), files);
        assert_eq!(manifest(out)["complete"], true);
    }
    // No Ray process outlives gluemap (the bridge closes the executor, which shuts down the Ray
    // instance it started).
    std::thread::sleep(std::time::Duration::from_secs(2));
    assert_eq!(ray_processes(), ray_before, "Ray processes left behind");
}

#[test]
fn python_retriever_replaces_the_built_in_by_config_alone() {
    let Some(python) = require_pycolmap("python_retriever_replaces_the_built_in_by_config_alone") else { return };
    let so = plugin_library("libgluemap_python_retriever.so", "gluemap-python-retriever");
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    synth_turntable(d, 12, "400x300");
    let local = "backend = \"synthetic\"\n[local.options]\npreset = \"exact\"\nscene = \"scene\"";
    let exhaustive = config(d, "exhaustive", local, "");
    // SALAD's preprocessing, batching and kNN with the stand-in network (descriptors from the
    // ground-truth cameras): every image retrieves its 4 nearest, on a ring those 1 and 2 away.
    let retrieval = format!(
        "[plugins]\nload = [\"{}\"]\n[retrieval]\nretriever = \"python\"\n[retrieval.options]\nadapter = \"standin-salad\"\nscene = \"scene\"\nnum_neighbors = 4\nbatch_size = 5\npython_executable = \"{}\"",
        so.display(),
        python.display()
    );
    let salad = config(d, "salad", local, &retrieval);
    for cfg in [&exhaustive, &salad] {
        let o = run_gluemap(&["-q", "--config", cfg.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (e, s) = (report(&d.join("out_exhaustive")), report(&d.join("out_salad")));
    assert_eq!(e["matching"]["candidate_pairs"], 66, "12 images: every pair");
    assert_eq!(s["matching"]["candidate_pairs"], 24, "the ring's 24 pairs 1 or 2 apart: {}", s["matching"]);
    // The view graph holds only those edges: every star's members are 1 or 2 from its centre.
    for star in stars(&d.join("out_salad")) {
        let ids: Vec<i64> = star["star"].as_array().unwrap().iter().map(|v| v.as_i64().unwrap()).collect();
        for m in &ids[1..] {
            let gap = (m - ids[0]).rem_euclid(12);
            assert!([1, 2, 10, 11].contains(&gap), "star {ids:?}: {m} is not a ring neighbour of {}", ids[0]);
        }
    }
    assert_eq!(s["evaluation"]["registered"], 12, "{}", s["evaluation"]);
    // A bad adapter name stops the run before any work (exit 2), naming the known ones.
    let bad = config(d, "bad", local, &retrieval.replace("standin-salad", "netvlad"));
    let o = run_gluemap(&["-q", "--config", bad.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("unknown retriever adapter 'netvlad'") && err.contains("salad, standin-salad"), "{err}");
    assert!(!d.join("out_bad").exists());
}

#[test]
fn python_pair_scorer_removes_the_pairs_it_scores_as_doppelgangers() {
    let Some(python) = require_pycolmap("python_pair_scorer_removes_the_pairs_it_scores_as_doppelgangers") else {
        return;
    };
    let so = plugin_library("libgluemap_python_pair_scorer.so", "gluemap-python-pair-scorer");
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    synth_turntable(d, 12, "400x300");
    let local = "backend = \"synthetic\"\n[local.options]\npreset = \"exact\"\nscene = \"scene\"";
    let geometric = config(d, "geometric", local, "");
    // The DG++ adapter's loop and vote with the stand-in network (logits from the ground-truth
    // covisibility), told that images 1 and 12 (neighbours on the ring) are doppelgangers.
    let scoring = format!(
        "[plugins]\nload = [\"{}\"]\n[pair_scoring]\nscorer = \"python\"\n[pair_scoring.options]\nadapter = \"standin-dgpp\"\nscene = \"scene\"\nreject = [[\"000000.png\", \"000011.png\"]]\npython_executable = \"{}\"",
        so.display(),
        python.display()
    );
    let dgpp = config(d, "dgpp", local, &scoring);
    for cfg in [&geometric, &dgpp] {
        let o = run_gluemap(&["-q", "--config", cfg.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let star_of = |out: &str, centre: i64| -> Vec<i64> {
        stars(&d.join(out))
            .iter()
            .map(|s| s["star"].as_array().unwrap().iter().map(|v| v.as_i64().unwrap()).collect::<Vec<i64>>())
            .find(|ids| ids[0] == centre)
            .unwrap_or_else(|| panic!("no star of {centre} in {out}"))
    };
    // With the geometric score 1 and 12 are an edge of the view graph; with DG++ they are not,
    // and the run still registers every image.
    assert!(star_of("out_geometric", 1).contains(&12) && star_of("out_geometric", 12).contains(&1));
    assert!(!star_of("out_dgpp", 1).contains(&12), "{:?}", star_of("out_dgpp", 1));
    assert!(!star_of("out_dgpp", 12).contains(&1), "{:?}", star_of("out_dgpp", 12));
    let (g, p) = (report(&d.join("out_geometric")), report(&d.join("out_dgpp")));
    assert!(
        p["view_graph"]["edges"].as_u64() < g["view_graph"]["edges"].as_u64(),
        "{} vs {}",
        p["view_graph"],
        g["view_graph"]
    );
    assert_eq!(p["evaluation"]["registered"], 12, "{}", p["evaluation"]);
}

/// The tracker bridge (`plugins/python-tracker`, ABI kind 6) with the VGGSfM adapter and the
/// stand-in tracker network (noise-free tracks from the ground truth): the centre's SIFT
/// keypoints go out as queries, every deep track comes back on the centre's keypoint and on the
/// ground-truth epipolar lines of the other members (the 1024-canvas layout and the
/// pixel-centre conversions both ways), and the tracks are snapped and merged with the SIFT
/// tracks: the run registers every image. A bad tracker option stops the run at validation.
#[test]
fn python_tracker_gives_deep_tracks_on_the_ground_truth() {
    let Some(python) = require_pycolmap("python_tracker_gives_deep_tracks_on_the_ground_truth") else { return };
    let so = plugin_library("libgluemap_python_tracker.so", "gluemap-python-tracker");
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    synth_turntable(d, 12, "400x300");
    let local = |extra: &str| {
        format!(
            "backend = \"synthetic\"\ntracker = \"python\"\n[local.options]\npreset = \"exact\"\nscene = \"scene\"\n\
             [local.tracker_options]\nadapter = \"standin-vggsfm\"\nscene = \"scene\"\nnum_queries = 64\n\
             python_executable = \"{}\"\n{extra}",
            python.display()
        )
    };
    let plugins = format!("[plugins]\nload = [\"{}\"]\n[tracks]\nuse = [\"sift\", \"deep\"]", so.display());
    let cfg = config(d, "deep", &local(""), &plugins);
    let o = run_gluemap(&["-q", "--config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));

    let gt = gluemap_interop::model::read_model(&d.join("scene/gt")).unwrap();
    let db = rusqlite::Connection::open(d.join("out_deep/database.db")).unwrap();
    let id_of = |name: &str| -> u32 {
        db.query_row("SELECT image_id FROM images WHERE name = ?1", [name], |r| r.get(0)).unwrap()
    };
    let gt_id: std::collections::HashMap<u32, u32> =
        gt.images.values().map(|im| (id_of(&im.name), im.image_id)).collect();
    let keypoints = |id: u32| -> Vec<[f64; 2]> {
        let blob: Vec<u8> = db.query_row("SELECT data FROM keypoints WHERE image_id = ?1", [id], |r| r.get(0)).unwrap();
        let cols: i64 = db.query_row("SELECT cols FROM keypoints WHERE image_id = ?1", [id], |r| r.get(0)).unwrap();
        let f: Vec<f32> = blob.chunks(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        f.chunks(cols as usize).map(|r| [r[0] as f64, r[1] as f64]).collect()
    };
    // |x̂_jᵀ E x̂_0| in normalized coordinates, times the focal length: pixels off the line.
    let epipolar_px = |(i, xi): (u32, [f64; 2]), (j, xj): (u32, [f64; 2])| -> f64 {
        let (gi, gj) = (gt_id[&i], gt_id[&j]);
        let rel = gt.cam_from_world(gj).unwrap() * gt.cam_from_world(gi).unwrap().inverse();
        let cam = |g: u32| &gt.cameras[&gt.images[&g].camera_id];
        let a = cam(gi).cam_from_img(&nalgebra::Vector2::new(xi[0], xi[1])).unwrap();
        let b = cam(gj).cam_from_img(&nalgebra::Vector2::new(xj[0], xj[1])).unwrap();
        let (a, b) = (nalgebra::Vector3::new(a.x, a.y, 1.0), nalgebra::Vector3::new(b.x, b.y, 1.0));
        let line = rel.translation.normalize().cross(&(rel.rotation * a));
        b.dot(&line).abs() / line.xy().norm() * cam(gj).mean_focal_length()
    };
    let (mut tracks, mut worst) = (0, 0.0f64);
    for star in stars(&d.join("out_deep")) {
        let centre = star["star"][0].as_u64().unwrap() as u32;
        let kp = keypoints(centre);
        for t in star["deep_tracks"].as_array().unwrap() {
            let obs: Vec<(u32, [f64; 2])> = serde_json::from_value(t.clone()).unwrap();
            assert_eq!(obs[0].0, centre, "a track starts at its query in the centre");
            let q = obs[0].1;
            assert!(
                kp.iter().any(|k| (k[0] - q[0]).abs() < 1e-3 && (k[1] - q[1]).abs() < 1e-3),
                "query {q:?} is not a keypoint of image {centre}"
            );
            for &o in &obs[1..] {
                worst = worst.max(epipolar_px(obs[0], o));
            }
            tracks += 1;
        }
    }
    let r = report(&d.join("out_deep"));
    eprintln!(
        "python tracker: {tracks} deep tracks, worst epipolar distance {worst:.2e} px; merge {}",
        r["deep_tracks"]
    );
    assert!(tracks >= 12 * 32, "{tracks} deep tracks");
    assert!(worst < 0.05, "a deep track is {worst} px off its ground-truth epipolar line");
    assert!(r["deep_tracks"]["snapped"].as_u64().unwrap() > 0, "{}", r["deep_tracks"]);
    assert_eq!(r["evaluation"]["registered"], 12, "{}", r["evaluation"]);

    // `gluemap plugins list` shows the bridge in the tracker slot and which adapters can run.
    let o = run_gluemap(&["plugins", "list", "--config", cfg.to_str().unwrap()]);
    let listed = String::from_utf8_lossy(&o.stdout);
    let slot = listed.split("\ntracker:\n").nth(1).unwrap_or_default();
    assert!(slot.contains("libgluemap_python_tracker.so"), "{listed}");
    assert!(slot.contains("adapter standin-vggsfm usable now"), "{listed}");
    assert!(slot.contains("adapter vggsfm") && slot.contains("NOT usable"), "{listed}");

    let bad = config(d, "bad", &local("colour = \"blue\""), &plugins);
    let o = run_gluemap(&["-q", "--config", bad.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("standin-vggsfm") && err.contains("colour"), "{err}");
    assert!(!d.join("out_bad").exists());
}
