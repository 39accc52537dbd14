//! `gluemap --config` on the inputs a COLMAP user brings, end to end on 8 views of the bundled
//! turntable (exact ground truth):
//!
//! * an existing database (`[run] database`) is imported, its features and matches reused, the
//!   relative poses it lacks recovered from E/F, and the source file left byte-identical;
//! * `[features] camera_params` stay fixed (and move with `refine_known_intrinsics`); an imported
//!   focal prior is refined unless `[run] database_intrinsics = "known"`;
//! * masks drop the keypoints on 0 pixels;
//! * images of two sizes get one camera per size;
//! * an imported database with one camera per image (COLMAP's default) is reconstructed on one
//!   camera when those cameras are identical (`[view_graph] merge_identical_cameras`), and keeps
//!   them apart when the option is off;
//! * `[run] ground_truth` scores the run as `gluemap eval` does;
//! * an output folder that holds a different run is refused and left untouched.

use std::path::{Path, PathBuf};

use gluemap_core::scene::Reconstruction;
use gluemap_interop::database::Database;
use gluemap_tests::{run_gluemap, tree_bytes};

/// The first `n` views of the bundled turntable, copied into `dir/images`.
fn turntable_subset(dir: &Path, n: usize) -> PathBuf {
    let src = gluemap_tests::repo_root().join("examples/turntable/images");
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for i in 0..n {
        let name = format!("{i:06}.png");
        std::fs::copy(src.join(&name), images.join(&name)).unwrap();
    }
    images
}

fn gt() -> PathBuf {
    gluemap_tests::repo_root().join("examples/turntable/gt")
}

fn write_config(path: &Path, run_keys: &str, rest: &str) -> PathBuf {
    std::fs::write(path, format!("[run]\nthreads = 2\nseed = 1\n{run_keys}\n{rest}\n")).unwrap();
    path.to_path_buf()
}

/// Runs the pipeline; returns stderr (the log) after asserting exit 0.
fn run_ok(cfg: &Path) -> String {
    let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(0), "{err}");
    err
}

fn model(out: &Path) -> Reconstruction {
    gluemap_interop::model::read_model(&out.join("sparse/0")).unwrap()
}

fn eval_json(gt: &Path, model: &Path) -> serde_json::Value {
    let out = run_gluemap(&["eval", "--gt", gt.to_str().unwrap(), "--model", model.to_str().unwrap(), "--json"]);
    assert_eq!(out.status.code(), Some(0), "eval failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn report(out: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap()
}

#[test]
fn identical_cameras_of_an_imported_database_become_one() {
    let tmp = tempfile::tempdir().unwrap();
    let images = turntable_subset(tmp.path(), 8);
    // A database as COLMAP's extractor makes it: one camera per image, all with the same guess.
    let first = tmp.path().join("per_image");
    let cfg = write_config(
        &tmp.path().join("per_image.toml"),
        &format!("images = \"{}\"\noutput = \"{}\"", images.display(), first.display()),
        "[features]\nintrinsics_mode = \"per-image\"",
    );
    let log = run_ok(&cfg);
    // The merge (on by default) leaves the cameras the run extracted itself as the user asked.
    assert_eq!(model(&first).cameras.len(), 8, "per-image extraction keeps one camera per image");
    assert!(!log.contains("cameras become"), "{log}");
    let merged = &report(&first)["view_graph"]["merged_cameras"];
    assert_eq!((merged["cameras_before"].as_u64(), merged["cameras_after"].as_u64()), (Some(8), Some(8)));
    let source = tmp.path().join("colmap.db");
    std::fs::copy(first.join("database.db"), &source).unwrap();
    assert_eq!(Database::open_read_only(&source).unwrap().num_cameras().unwrap(), 8);

    for (name, merge) in [("merged", true), ("separate", false)] {
        let out = tmp.path().join(name);
        let cfg = write_config(
            &tmp.path().join(format!("{name}.toml")),
            &format!(
                "images = \"{}\"\ndatabase = \"{}\"\noutput = \"{}\"\nground_truth = \"{}\"",
                images.display(),
                source.display(),
                out.display(),
                gt().display()
            ),
            &format!("[view_graph]\nmerge_identical_cameras = {merge}"),
        );
        let log = run_ok(&cfg);
        let m = model(&out);
        assert_eq!(m.registered_image_ids().len(), 8, "{name}");
        let merged = &report(&out)["view_graph"]["merged_cameras"];
        if merge {
            assert!(log.contains("8 cameras become 1"), "{log}");
            assert_eq!(m.cameras.len(), 1, "{name}: {:?}", m.cameras.keys().collect::<Vec<_>>());
            let only = *m.cameras.keys().next().unwrap();
            assert!(m.images.values().all(|im| im.camera_id == only));
            assert_eq!((merged["cameras_before"].as_u64(), merged["cameras_after"].as_u64()), (Some(8), Some(1)));
        } else {
            assert_eq!(m.cameras.len(), 8, "{name}");
            assert!(merged.is_null(), "{merged}");
        }
        // The output database keeps the imported cameras.
        assert_eq!(Database::open_read_only(out.join("database.db")).unwrap().num_cameras().unwrap(), 8);
    }
}

#[test]
fn an_imported_database_is_reused_and_its_missing_poses_recovered() {
    let tmp = tempfile::tempdir().unwrap();
    let images = turntable_subset(tmp.path(), 8);
    let first = tmp.path().join("first");
    let cfg = write_config(
        &tmp.path().join("first.toml"),
        &format!(
            "images = \"{}\"\noutput = \"{}\"\nground_truth = \"{}\"",
            images.display(),
            first.display(),
            gt().display()
        ),
        "",
    );
    run_ok(&cfg);
    assert_eq!(model(&first).registered_image_ids().len(), 8);

    // `[run] ground_truth`: the run's own score is `gluemap eval`'s.
    let in_run = &report(&first)["evaluation"];
    let eval = eval_json(&gt(), &first.join("sparse"));
    for t in ["1", "3", "5"] {
        let (a, b) = (in_run["auc"][t].as_f64(), eval["auc"][t].as_f64());
        assert!(a.is_some() && a == b, "AUC@{t}: report {in_run} vs eval {eval}");
    }
    assert_eq!(in_run["registered"], eval["registered"], "{in_run} vs {eval}");

    // A COLMAP-made database stores no relative pose for most pairs: strip them all from a copy.
    let source = tmp.path().join("colmap.db");
    std::fs::copy(first.join("database.db"), &source).unwrap();
    {
        let conn = rusqlite::Connection::open(&source).unwrap();
        let n = conn.execute("UPDATE two_view_geometries SET qvec = NULL, tvec = NULL", []).unwrap();
        assert!(n >= 20, "only {n} two-view geometries");
    }
    let source_bytes = std::fs::read(&source).unwrap();
    let second = tmp.path().join("second");
    let cfg = write_config(
        &tmp.path().join("second.toml"),
        &format!(
            "images = \"{}\"\ndatabase = \"{}\"\noutput = \"{}\"",
            images.display(),
            source.display(),
            second.display()
        ),
        "",
    );
    let log = run_ok(&cfg);
    assert!(log.contains("0 extracted") && log.contains("8 already in the database"), "features recomputed: {log}");
    assert!(log.contains(" 0 processed"), "matches recomputed: {log}");
    assert_eq!(std::fs::read(&source).unwrap(), source_bytes, "the source database was written");
    // The poses recovered from E/F give the model the stored poses gave.
    let same = eval_json(&first.join("sparse/0"), &second.join("sparse"));
    assert_eq!(same["registered"], 8, "{same}");
    assert!(same["auc"]["1"].as_f64().unwrap() > 95.0, "{same}");

    // The first run's folder is not this run's: refused, and left as it was.
    let before = tree_bytes(&first);
    let cfg = write_config(
        &tmp.path().join("other.toml"),
        &format!(
            "images = \"{}\"\ndatabase = \"{}\"\noutput = \"{}\"",
            images.display(),
            source.display(),
            first.display()
        ),
        "",
    );
    let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("holds a different run"), "{err}");
    assert!(tree_bytes(&first) == before, "the other run's folder was changed");
}

/// An imported camera flagged `prior_focal_length = 1` holds a focal length that COLMAP writes
/// for EXIF guesses and for calibrations alike. By default (`[run] database_intrinsics =
/// "prior"`) it is a starting value that the run refines, as COLMAP's mappers refine it: a prior
/// 12 % short of the true focal length ends within 2 % of it. With `database_intrinsics =
/// "known"` it is held fixed, exactly; an unknown value is refused (exit 2).
#[test]
fn imported_focal_priors_are_refined_unless_declared_known() {
    let tmp = tempfile::tempdir().unwrap();
    let images = turntable_subset(tmp.path(), 8);
    let first = tmp.path().join("first");
    let cfg = write_config(
        &tmp.path().join("first.toml"),
        &format!("images = \"{}\"\noutput = \"{}\"", images.display(), first.display()),
        "",
    );
    run_ok(&cfg);
    let true_focal = 686.242_214_563_058_7;
    let prior = 0.88 * true_focal;
    let source = tmp.path().join("prior.db");
    std::fs::copy(first.join("database.db"), &source).unwrap();
    {
        let conn = rusqlite::Connection::open(&source).unwrap();
        let (id, blob): (i64, Vec<u8>) =
            conn.query_row("SELECT camera_id, params FROM cameras", [], |r| Ok((r.get(0)?, r.get(1)?))).unwrap();
        let mut params: Vec<f64> = blob.chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect();
        params[0] = prior;
        let blob: Vec<u8> = params.iter().flat_map(|p| p.to_le_bytes()).collect();
        conn.execute(
            "UPDATE cameras SET params = ?1, prior_focal_length = 1 WHERE camera_id = ?2",
            rusqlite::params![blob, id],
        )
        .unwrap();
    }
    let run = |name: &str, intrinsics: &str| {
        let out = tmp.path().join(name);
        let cfg = write_config(
            &tmp.path().join(format!("{name}.toml")),
            &format!(
                "images = \"{}\"\ndatabase = \"{}\"\noutput = \"{}\"{intrinsics}",
                images.display(),
                source.display(),
                out.display()
            ),
            "",
        );
        (out, cfg)
    };
    let (prior_out, cfg) = run("as_prior", "");
    run_ok(&cfg);
    let rec = model(&prior_out);
    assert_eq!(rec.registered_image_ids().len(), 8);
    let focal = rec.cameras.values().next().unwrap().params[0];
    assert!((focal - true_focal).abs() < 0.02 * true_focal, "prior {prior} refined to {focal}, true {true_focal}");
    let (known_out, cfg) = run("as_known", "\ndatabase_intrinsics = \"known\"");
    run_ok(&cfg);
    for cam in model(&known_out).cameras.values() {
        assert_eq!(cam.params[0], prior, "a known focal length moved");
    }
    let (bad_out, cfg) = run("bad", "\ndatabase_intrinsics = \"calibrated\"");
    let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("database_intrinsics") && err.contains("prior, known"), "{err}");
    assert!(!bad_out.exists());
}

/// `[matching] search = "ivf"` runs through `gluemap --config`: the report names the search and
/// the run reconstructs every view.
#[test]
fn the_inverted_file_search_runs_from_the_config() {
    let tmp = tempfile::tempdir().unwrap();
    let images = turntable_subset(tmp.path(), 8);
    let out = tmp.path().join("ivf");
    let cfg = write_config(
        &tmp.path().join("ivf.toml"),
        &format!("images = \"{}\"\noutput = \"{}\"", images.display(), out.display()),
        "[matching]\nsearch = \"ivf\"\n",
    );
    let log = run_ok(&cfg);
    let search = report(&out)["matching"]["search"].as_str().unwrap_or_default().to_string();
    assert!(search.starts_with("ivf (") && search.ends_with(" probes)"), "report.json matching.search = {search:?}");
    assert!(log.contains(&format!("{search} search")), "{log}");
    assert_eq!(model(&out).registered_image_ids().len(), 8);
}

#[test]
fn known_intrinsics_stay_fixed_and_masks_drop_keypoints() {
    let tmp = tempfile::tempdir().unwrap();
    let images = turntable_subset(tmp.path(), 8);
    // Mask the left half of the first view.
    let masks = tmp.path().join("masks");
    std::fs::create_dir(&masks).unwrap();
    let mask = image::GrayImage::from_fn(640, 480, |x, _| image::Luma([if x < 320 { 0 } else { 255 }]));
    mask.save(masks.join("000000.png.png")).unwrap();
    // The true focal length and principal point, SIMPLE_RADIAL (f, cx, cy, k) with k = 0.
    let params = [686.242_214_563_058_7, 320.0, 240.0, 0.0];
    let param_text = params.map(|p| p.to_string()).join(", ");
    let run = |name: &str, refine: bool| {
        let out = tmp.path().join(name);
        let cfg = write_config(
            &tmp.path().join(format!("{name}.toml")),
            &format!("images = \"{}\"\nmasks = \"{}\"\noutput = \"{}\"", images.display(), masks.display(), out.display()),
            &format!(
                "[features]\ncamera_params = \"{param_text}\"\n[bundle_adjustment]\nrefine_known_intrinsics = {refine}\n"
            ),
        );
        run_ok(&cfg);
        out
    };
    let fixed = run("fixed", false);
    let rec = model(&fixed);
    assert_eq!(rec.registered_image_ids().len(), 8);
    assert_eq!(rec.cameras.len(), 1);
    for cam in rec.cameras.values() {
        assert_eq!(cam.params, params, "known intrinsics moved");
    }
    let db = Database::open_read_only(fixed.join("database.db")).unwrap();
    let rows = db.read_all_images().unwrap();
    let masked = rows.iter().find(|r| r.name == "000000.png").unwrap();
    let kp = db.read_keypoints(masked.image_id).unwrap().unwrap();
    assert!(kp.len() > 100, "{} keypoints", kp.len());
    assert!((0..kp.len()).all(|i| kp.xy(i).unwrap()[0] >= 320.0), "a keypoint on a masked pixel");
    let unmasked = rows.iter().find(|r| r.name == "000001.png").unwrap();
    let kp1 = db.read_keypoints(unmasked.image_id).unwrap().unwrap();
    assert!((0..kp1.len()).any(|i| kp1.xy(i).unwrap()[0] < 320.0), "the unmasked view lost its left half");

    let refined = run("refined", true);
    let rec = model(&refined);
    let cam = rec.cameras.values().next().unwrap();
    assert_ne!(cam.params, params, "refine_known_intrinsics = true left the intrinsics untouched");
    assert!((cam.params[0] - params[0]).abs() < 0.02 * params[0], "focal {} vs {}", cam.params[0], params[0]);
}

#[test]
fn images_of_two_sizes_get_one_camera_each() {
    let tmp = tempfile::tempdir().unwrap();
    let images = turntable_subset(tmp.path(), 10);
    for i in 5..10 {
        let p = images.join(format!("{i:06}.png"));
        let img = image::open(&p).unwrap();
        img.resize_exact(480, 360, image::imageops::FilterType::Triangle).save(&p).unwrap();
    }
    let out = tmp.path().join("out");
    let cfg = write_config(
        &tmp.path().join("sizes.toml"),
        &format!("images = \"{}\"\noutput = \"{}\"", images.display(), out.display()),
        "",
    );
    run_ok(&cfg);
    let rec = model(&out);
    assert!(rec.registered_image_ids().len() >= 9, "{} of 10 registered", rec.registered_image_ids().len());
    let mut sizes: Vec<(u64, u64)> = rec.cameras.values().map(|c| (c.width, c.height)).collect();
    sizes.sort();
    assert_eq!(sizes, vec![(480, 360), (640, 480)]);
    for image in rec.images.values() {
        let cam = &rec.cameras[&image.camera_id];
        let index: usize = image.name[..6].parse().unwrap();
        let expected = if index < 5 { (640, 480) } else { (480, 360) };
        assert_eq!((cam.width, cam.height), expected, "{}", image.name);
    }
    // The two cameras are one lens at two resolutions: their focal lengths scale with the size.
    let f = |w: u64| rec.cameras.values().find(|c| c.width == w).unwrap().params[0];
    let ratio = f(480) / f(640);
    assert!((ratio - 0.75).abs() < 0.02, "focal ratio {ratio}");
}

/// `[motion_averaging] star_scale_init` is checked before any work: an unknown value is exit 2
/// naming the key and the known values, and no output folder is made.
#[test]
fn an_unknown_star_scale_start_is_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let images = turntable_subset(tmp.path(), 3);
    let out = tmp.path().join("out");
    let cfg = write_config(
        &tmp.path().join("bad.toml"),
        &format!("images = \"{}\"\noutput = \"{}\"", images.display(), out.display()),
        "[motion_averaging]\nstar_scale_init = \"mst\"\n",
    );
    let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("star_scale_init") && err.contains("unit, tree"), "{err}");
    assert!(!out.exists());
}

/// Each of `values` for `[bundle_adjustment] key` exits 2 before any work, with a message that
/// names the key and says `expected`.
fn bundle_adjustment_values_are_refused(key: &str, values: &[&str], expected: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let images = turntable_subset(tmp.path(), 3);
    let out = tmp.path().join("out");
    for bad in values {
        let cfg = write_config(
            &tmp.path().join("bad.toml"),
            &format!("images = \"{}\"\noutput = \"{}\"", images.display(), out.display()),
            &format!("[bundle_adjustment]\n{key} = {bad}\n"),
        );
        let o = run_gluemap(&["--config", cfg.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{key} = {bad}: {err}");
        assert!(err.contains(key) && err.contains(expected), "{key} = {bad}: {err}");
        assert!(!out.exists());
    }
}

#[test]
fn a_virtual_weight_that_is_not_positive_is_refused_before_any_work() {
    bundle_adjustment_values_are_refused("virtual_weight", &["0.0", "-0.5", "nan"], "positive");
}

#[test]
fn a_second_pass_threshold_that_is_not_a_fraction_is_refused_before_any_work() {
    bundle_adjustment_values_are_refused("second_pass_min_focal_change", &["-0.1", "nan", "inf"], ">= 0");
}
