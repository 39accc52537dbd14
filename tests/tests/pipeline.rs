//! `gluemap --config` end to end on a rendered scene with exact ground truth: a model comes out
//! and scores well, two runs give the same bytes, a run killed (`kill -9`) in three different
//! stages and started again gives the same model as an uninterrupted run, and bad input exits 2
//! with a message that names the problem without touching what the user had on disk.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use gluemap_tests::{gluemap_binary, run_gluemap, tree_bytes};
use rand::{Rng, SeedableRng};

/// The bundled example: 24 ray-traced views of a turntable (`gluemap synth --scene turntable
/// --images 24 --size 640x480 --seed 0`) with exact ground truth, committed in examples/.
fn turntable() -> PathBuf {
    gluemap_tests::repo_root().join("examples").join("turntable")
}

fn write_config(dir: &Path, images: &Path, output: &Path, extra: &str) -> PathBuf {
    let cfg = dir.join("pipeline.toml");
    let text = format!(
        "[run]\nimages = \"{}\"\noutput = \"{}\"\nthreads = 2\nseed = 3\n{extra}\n",
        images.display(),
        output.display()
    );
    std::fs::write(&cfg, text).unwrap();
    cfg
}

fn eval_json(gt: &Path, model: &Path) -> serde_json::Value {
    let out = run_gluemap(&["eval", "--gt", gt.to_str().unwrap(), "--model", model.to_str().unwrap(), "--json"]);
    assert_eq!(out.status.code(), Some(0), "eval failed");
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn turntable_reconstructs_accurately_and_deterministically() {
    let scene = &turntable();
    let tmp = tempfile::tempdir().unwrap();
    let out_a = tmp.path().join("a");
    let cfg = write_config(tmp.path(), &scene.join("images"), &out_a, "");
    let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out_a.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["counts"]["images"], 24, "{report}");
    let eval = eval_json(&scene.join("gt"), &out_a.join("sparse"));
    assert_eq!(eval["registered"], 24, "{eval}");
    // Measured 93.5 / 97.8 / 98.7 (release and bench-fast builds); COLMAP's global mapper scores
    // this kind of scene at 92.9 / 97.6 / 98.6 (bench/synth/results.md).
    let auc1 = eval["auc"]["1"].as_f64().unwrap();
    let auc5 = eval["auc"]["5"].as_f64().unwrap();
    assert!(auc1 > 90.0 && auc5 > 98.0, "AUC@1 {auc1}, AUC@5 {auc5}: {eval}");
    assert!(out_a.join("database.db").is_file() && out_a.join("sparse/coarse/0/images.bin").is_file());
    for stage in ["features", "matching", "view_graph", "local", "motion_averaging", "bundle_adjustment"] {
        assert!(report["stages"].as_array().unwrap().iter().any(|s| s["name"] == stage), "{stage} missing: {report}");
    }
    // The matcher names its kernel; view-graph calibration ran and, on a turntable (optical axes
    // that meet), kept the camera's focal length with the reason.
    let kernel = report["matching"]["kernel"].as_str().unwrap_or_default();
    assert!(["Amx", "Avx512Vnni", "Avx2", "Scalar"].contains(&kernel), "{report}");
    let calibration = &report["view_graph"]["calibration"];
    assert_eq!(calibration["cameras"].as_array().map(Vec::len), Some(0), "{calibration}");
    let rejected = calibration["rejected_cameras"].as_array().unwrap();
    assert!(
        rejected.len() == 1 && rejected[0]["reason"].as_str().unwrap().contains("do not determine"),
        "{rejected:?}"
    );

    // report.html: one self-contained page (no script) with the charts and every image.
    let html = std::fs::read_to_string(out_a.join("report.html")).unwrap();
    assert!(html.starts_with("<!DOCTYPE html>") && !html.contains("<script"), "report.html");
    assert_eq!(html.matches("<svg").count(), 6, "stages, view graph, 2 views, 2 histograms");
    // No [run] ground_truth here: no accuracy section (bench/report/screenshot.sh shows one).
    assert!(html.contains("24 images, ") && !html.contains("AUC of the relative-pose error"));
    assert!(html.contains("<td>000023.png</td><td>sparse/0</td>"));

    // The refinement moved the focal length by 11 % (768 -> 686 px), under the second pass's
    // default 20 %: one pass.
    assert!(report["second_pass"].is_null(), "{report}");
    // The refinement reports the views it relocalized (none on this clean turntable).
    assert_eq!(report["refinement"][0]["relocalized"].as_array().map(Vec::len), Some(0), "{report}");

    // Same seed, same threads, another folder: the same bytes.
    let out_b = tmp.path().join("b");
    let cfg_b = write_config(tmp.path(), &scene.join("images"), &out_b, "");
    assert_eq!(run_gluemap(&["--config", cfg_b.to_str().unwrap()]).status.code(), Some(0));
    assert!(tree_bytes(&out_a.join("sparse")) == tree_bytes(&out_b.join("sparse")), "two runs differ");

    // A rerun finds every stage in the cache and leaves the model as it was.
    assert_eq!(run_gluemap(&["--config", cfg_b.to_str().unwrap()]).status.code(), Some(0));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out_b.join("report.json")).unwrap()).unwrap();
    for s in report["stages"].as_array().unwrap() {
        if s["name"] != "view_graph" {
            assert_eq!(s["cached"], true, "{s}");
        }
    }
    assert!(tree_bytes(&out_a.join("sparse")) == tree_bytes(&out_b.join("sparse")));
    // [export] writes the final model in every format at the end of the run (the models
    // themselves are cached: exports are not part of any stage's key).
    let o = run_gluemap(&[
        "--config",
        cfg_b.to_str().unwrap(),
        "--set",
        r#"export.formats=["undistorted", "nerfstudio", "ply"]"#,
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let export = out_b.join("export/0");
    let undistorted = gluemap_interop::model::read_model(&export.join("undistorted/sparse")).unwrap();
    assert_eq!(undistorted.registered_image_ids().len(), 24);
    assert!(undistorted.cameras.values().all(|c| c.model == gluemap_core::scene::CameraModelId::Pinhole));
    for image in undistorted.images.values() {
        assert!(export.join("undistorted/images").join(&image.name).is_file(), "{}", image.name);
    }
    let transforms: serde_json::Value =
        serde_json::from_slice(&std::fs::read(export.join("nerfstudio/transforms.json")).unwrap()).unwrap();
    assert_eq!(transforms["frames"].as_array().map(Vec::len), Some(24));
    assert!(export.join("nerfstudio/images/000000.png").exists() && export.join("points3D.ply").is_file());
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out_b.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["exports"][0]["folder"], "export/0", "{report}");
    assert!(report["stages"].as_array().unwrap().iter().any(|s| s["name"] == "export"), "{report}");
    assert!(tree_bytes(&out_a.join("sparse")) == tree_bytes(&out_b.join("sparse")));
    // --from local recomputes from the stars on and still gives the same model.
    assert_eq!(run_gluemap(&["--config", cfg_b.to_str().unwrap(), "--from", "local"]).status.code(), Some(0));
    assert!(tree_bytes(&out_a.join("sparse")) == tree_bytes(&out_b.join("sparse")));
    let o = run_gluemap(&["--config", cfg_b.to_str().unwrap(), "--from", "nostage"]);
    assert_eq!(o.status.code(), Some(2));
    // Turning calibration off changes the later stages' keys (the stars are recomputed, not
    // reused); it rejected the focal length here, so the model is the same.
    let o = run_gluemap(&["--config", cfg_b.to_str().unwrap(), "--set", "view_graph.calibrate_focal_lengths=false"]);
    assert_eq!(o.status.code(), Some(0));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out_b.join("report.json")).unwrap()).unwrap();
    let local = report["stages"].as_array().unwrap().iter().find(|s| s["name"] == "local").unwrap();
    assert_eq!(local["cached"], false, "{report}");
    assert!(report["view_graph"].get("calibration").is_none(), "{report}");
    assert!(tree_bytes(&out_a.join("sparse")) == tree_bytes(&out_b.join("sparse")));
}

/// The second pass (`[bundle_adjustment] second_pass_min_focal_change`): the turntable's
/// optical axes meet, so view-graph calibration keeps the guess 1.2 · 640 = 768 px and the
/// refinement finds the true 686 px (−11 %). At a 5 % threshold the run goes once more from the
/// view graph on at the refined focal length; it keeps every image and the accuracy, says what it
/// did in report.json, caches its stages apart from the first pass's, and a rerun reuses it. (At
/// the default, 20 %, no second pass runs on this scene: `turntable_reconstructs_…` checks.)
#[test]
fn a_focal_length_the_refinement_moves_gets_a_second_pass() {
    let scene = &turntable();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let cfg = write_config(
        tmp.path(),
        &scene.join("images"),
        &out,
        "[bundle_adjustment]\nsecond_pass_min_focal_change = 0.05\n",
    );
    let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let pass = &report["second_pass"];
    assert_eq!(pass["kept"], "second", "{pass}");
    assert_eq!((pass["registered_first"].as_u64(), pass["registered_second"].as_u64()), (Some(24), Some(24)), "{pass}");
    let camera = &pass["cameras"][0];
    assert_eq!(camera["focal_length_before"], 768.0, "{pass}");
    let refined = camera["focal_length_after"].as_f64().unwrap();
    assert!((refined / 686.24 - 1.0).abs() < 0.01, "refined focal {refined}: {pass}");
    assert!(pass["reestimated_pairs"].as_u64().unwrap() > 0, "{pass}");
    for stage in ["local", "motion_averaging"] {
        assert!(out.join("cache/second_pass").join(stage).join("manifest.json").is_file(), "{stage}");
    }
    let eval = eval_json(&scene.join("gt"), &out.join("sparse"));
    assert_eq!(eval["registered"], 24, "{eval}");
    let auc1 = eval["auc"]["1"].as_f64().unwrap();
    assert!(auc1 > 90.0, "AUC@1 {auc1}: {eval}");
    // The coarse model written is the second pass's: at the refined focal length.
    let coarse = gluemap_interop::model::read_model(&out.join("sparse/coarse/0")).unwrap();
    let focal = coarse.cameras.values().next().unwrap().mean_focal_length();
    assert!((focal - refined).abs() < 1e-6, "coarse focal {focal}, refined {refined}");
    // A rerun finds the refinement (both passes) in the cache and reports the second pass again.
    let model = tree_bytes(&out.join("sparse"));
    assert_eq!(run_gluemap(&["--config", cfg.to_str().unwrap()]).status.code(), Some(0));
    let again: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let ba = again["stages"].as_array().unwrap().iter().find(|s| s["name"] == "bundle_adjustment").unwrap();
    assert_eq!(ba["cached"], true, "{again}");
    assert_eq!(again["second_pass"], report["second_pass"]);
    assert!(tree_bytes(&out.join("sparse")) == model);
}

/// Waits until `stage`'s manifest says it started (not complete), or the process ends.
fn wait_for_stage(child: &mut std::process::Child, out: &Path, stage: &str) -> bool {
    let manifest = out.join("cache").join(stage).join("manifest.json");
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(600) {
        if let Ok(Some(_)) = child.try_wait() {
            return false;
        }
        if let Ok(text) = std::fs::read_to_string(&manifest) {
            if text.contains("\"complete\": false") {
                return true;
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    false
}

#[test]
fn killed_runs_resume_to_the_same_model() {
    let scene = &turntable();
    let tmp = tempfile::tempdir().unwrap();
    let reference = tmp.path().join("reference");
    let cfg_ref = write_config(tmp.path(), &scene.join("images"), &reference, "");
    assert_eq!(run_gluemap(&["--config", cfg_ref.to_str().unwrap()]).status.code(), Some(0));

    let out = tmp.path().join("killed");
    let dir = tmp.path().join("k");
    std::fs::create_dir(&dir).unwrap();
    let cfg = write_config(&dir, &scene.join("images"), &out, "");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut killed_in = Vec::new();
    for stage in ["features", "local", "bundle_adjustment"] {
        let mut child = Command::new(gluemap_binary())
            .args(["--config", cfg.to_str().unwrap(), "-q"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        if wait_for_stage(&mut child, &out, stage) {
            std::thread::sleep(Duration::from_millis(rng.random_range(0..150)));
            let _ = child.kill(); // SIGKILL
            killed_in.push(stage);
        }
        let _ = child.wait();
    }
    assert!(killed_in.len() >= 2, "could not interrupt the run in enough stages: {killed_in:?}");
    let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0));
    assert!(
        tree_bytes(&reference.join("sparse")) == tree_bytes(&out.join("sparse")),
        "the resumed run (killed in {killed_in:?}) differs from the uninterrupted one"
    );
}

#[test]
fn bad_input_exits_2_and_keeps_the_users_files() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |images: &Path, out: &Path, extra: &str| {
        let cfg = write_config(tmp.path(), images, out, extra);
        let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
        (o.status.code(), String::from_utf8_lossy(&o.stderr).to_string())
    };
    // Empty folder.
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let (code, err) = run(&empty, &tmp.path().join("o1"), "");
    assert_eq!(code, Some(2));
    assert!(err.contains("no JPEG/PNG/TIFF images"), "{err}");
    // One image, and corrupt files: fewer than two readable images.
    let one = tmp.path().join("one");
    std::fs::create_dir(&one).unwrap();
    std::fs::copy(turntable().join("images/000000.png"), one.join("a.png")).unwrap();
    std::fs::write(one.join("b.jpg"), b"not a jpeg").unwrap();
    let (code, err) = run(&one, &tmp.path().join("o2"), "");
    assert_eq!(code, Some(2));
    assert!(err.contains("1 image(s) with features"), "{err}");
    // An output folder that holds something else is refused and left as it was.
    let foreign = tmp.path().join("foreign");
    std::fs::create_dir(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), b"mine").unwrap();
    let (code, err) = run(&turntable().join("images"), &foreign, "");
    assert_eq!(code, Some(2));
    assert!(err.contains("not a gluemap output folder"), "{err}");
    assert_eq!(std::fs::read(foreign.join("notes.txt")).unwrap(), b"mine");
    // An unknown plugin name names the slot and the known names.
    let (code, err) = run(&turntable().join("images"), &tmp.path().join("o3"), "[local]\nbackend = \"nope\"\n");
    assert_eq!(code, Some(2));
    assert!(err.contains("nope") && err.contains("classical"), "{err}");
    assert!(!tmp.path().join("o3").exists());
    // A re-estimation option out of range names the key; nothing is written.
    let (code, err) =
        run(&turntable().join("images"), &tmp.path().join("o4"), "[view_graph]\nrelative_pose_max_error_px = -1.0\n");
    assert_eq!(code, Some(2));
    assert!(err.contains("relative_pose_max_error_px"), "{err}");
    assert!(!tmp.path().join("o4").exists());
    // An unknown export format names the known ones before anything runs.
    let (code, err) = run(&turntable().join("images"), &tmp.path().join("o5"), "[export]\nformats = [\"gltf\"]\n");
    assert_eq!(code, Some(2));
    assert!(err.contains("gltf") && err.contains("undistorted, nerfstudio, ply"), "{err}");
    assert!(!tmp.path().join("o5").exists());
    // An unknown executor, and Ray for a backend that is not the Python bridge.
    for (local, needle) in
        [("executor = \"spark\"", "known values are local, ray"), ("executor = \"ray\"", "needs backend = \"python\"")]
    {
        let (code, err) = run(&turntable().join("images"), &tmp.path().join("o6"), &format!("[local]\n{local}\n"));
        assert_eq!(code, Some(2));
        assert!(err.contains(needle), "{err}");
        assert!(!tmp.path().join("o6").exists());
    }
    // An unknown descriptor search, and probes out of range, name the key.
    for (matching, needle) in [
        ("search = \"fast\"", "known values are exact, ivf"),
        ("search = \"ivf\"\nivf_num_probes = 0", "ivf_num_probes = 0"),
    ] {
        let (code, err) =
            run(&turntable().join("images"), &tmp.path().join("o7"), &format!("[matching]\n{matching}\n"));
        assert_eq!(code, Some(2));
        assert!(err.contains("[matching]") && err.contains(needle), "{err}");
        assert!(!tmp.path().join("o7").exists());
    }
    // A database that is not a COLMAP database.
    let bogus = tmp.path().join("bogus.db");
    std::fs::write(&bogus, b"SQLite format 3\0garbage").unwrap();
    let before = std::fs::read(&bogus).unwrap();
    let cfg = tmp.path().join("db.toml");
    std::fs::write(
        &cfg,
        format!("[run]\ndatabase = \"{}\"\noutput = \"{}\"\n", bogus.display(), tmp.path().join("o4").display()),
    )
    .unwrap();
    let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(&bogus).unwrap(), before, "the source database was changed");
}
