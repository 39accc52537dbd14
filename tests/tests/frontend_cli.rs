//! The front end end-to-end: `gluemap features` and `gluemap match` on real and on broken images.
//!
//! * Bad files (0 bytes, a truncated JPEG, a text file named `.jpg`, a 1x1 PNG, a 20000x8 PNG) are
//!   skipped with one warning that lists them all (exit 0), and the database stays consistent
//!   (one camera, rig and frame per good image, keypoints and descriptors for each); with
//!   `--on-bad-image stop` the run exits 2 naming the file and writes nothing for it. A rerun is
//!   a no-op (resumable).
//! * Four fountain-P11 images (extracted at half size to keep the dev profile fast): features +
//!   exhaustive matching, then pycolmap 4.2.1 reads our database and its incremental mapper
//!   registers all four images.

use std::path::{Path, PathBuf};

use gluemap_interop::database::{pair_id_from_image_ids, Database};
use gluemap_tests::{python_script, require_pycolmap, run_gluemap, run_python, shared_data_dir};
use image::{DynamicImage, ImageBuffer, ImageFormat, Luma};

fn fountain(name: &str) -> PathBuf {
    shared_data_dir().join("fountain-P11").join("images").join(name)
}

fn write_png(path: &Path, w: u32, h: u32) {
    let img = ImageBuffer::from_fn(w, h, |x, y| Luma([((x * 37 + y * 91) % 251) as u8]));
    DynamicImage::ImageLuma8(img).save_with_format(path, ImageFormat::Png).unwrap();
}

/// Every image has keypoints and descriptors of the same length, one camera, rig and frame each.
fn assert_consistent(db: &Path, expect_images: &[&str]) {
    let db = Database::open_read_only(db).unwrap();
    let mut names: Vec<String> = db.read_all_images().unwrap().into_iter().map(|r| r.name).collect();
    names.sort();
    assert_eq!(names, expect_images);
    for row in db.read_all_images().unwrap() {
        let k = db.read_keypoints(row.image_id).unwrap().expect("keypoints");
        let d = db.read_descriptors(row.image_id).unwrap().expect("descriptors");
        assert_eq!((k.cols, d.cols), (6, 128));
        assert_eq!(k.rows, d.rows);
        assert!(k.rows > 0, "{}: no keypoints", row.name);
    }
    let n = expect_images.len() as u64;
    assert_eq!((db.num_cameras().unwrap(), db.num_rigs().unwrap(), db.num_frames().unwrap()), (n, n, n));
}

#[test]
fn bad_images_are_skipped_or_stop_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir_all(images.join("sub")).unwrap();
    // One good image (a real photo) and five bad files.
    let jpeg = std::fs::read(fountain("0000.jpg")).unwrap();
    std::fs::write(images.join("good.jpg"), &jpeg).unwrap();
    std::fs::write(images.join("empty.jpg"), b"").unwrap();
    std::fs::write(images.join("sub/truncated.jpg"), &jpeg[..jpeg.len() / 3]).unwrap();
    std::fs::write(images.join("text.jpg"), b"this is not an image\n").unwrap();
    write_png(&images.join("tiny.png"), 1, 1);
    write_png(&images.join("wide.png"), 20000, 8);
    std::fs::write(images.join("notes.txt"), b"ignored: not an image extension").unwrap();
    let bad = ["empty.jpg", "sub/truncated.jpg", "text.jpg", "tiny.png", "wide.png"];

    let db = dir.path().join("skip.db");
    let db_s = db.to_str().unwrap();
    let img_s = images.to_str().unwrap();
    let common = ["--max-image-size", "512", "--threads", "2"];
    let mut args = vec!["features", "--images", img_s, "--database", db_s];
    args.extend(common);
    let out = run_gluemap(&args);
    assert_eq!(out.status.code(), Some(0));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.matches("skipped 5 bad image(s)").count(), 1, "one summary warning");
    for name in bad {
        assert!(stderr.contains(&format!("  {name}: ")), "warning lists {name}");
    }
    assert!(stderr.contains("truncated") && stderr.contains("20000x8") && stderr.contains("empty"), "{stderr}");
    assert_consistent(&db, &["good.jpg"]);

    // Rerun: nothing new is written (the good image already has keypoints).
    let before = Database::open_read_only(&db).unwrap().num_keypoints().unwrap();
    assert_eq!(run_gluemap(&args).status.code(), Some(0));
    assert_consistent(&db, &["good.jpg"]);
    assert_eq!(Database::open_read_only(&db).unwrap().num_keypoints().unwrap(), before);

    // --on-bad-image stop: exit 2 at the first bad image in name order ("empty.jpg"), nothing of
    // it written; images before it are complete.
    let db2 = dir.path().join("stop.db");
    let db2_s = db2.to_str().unwrap();
    let mut args = vec!["features", "--images", img_s, "--database", db2_s, "--on-bad-image", "stop"];
    args.extend(common);
    let out = run_gluemap(&args);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("empty.jpg"), "{stderr}");
    assert_consistent(&db2, &[]);

    // Input errors: a missing image folder, a database that is not a database.
    let out = run_gluemap(&["features", "--images", "/nonexistent/images", "--database", db_s]);
    assert_eq!(out.status.code(), Some(2));
    let not_db = dir.path().join("not.db");
    std::fs::write(&not_db, b"not sqlite").unwrap();
    let out = run_gluemap(&["features", "--images", img_s, "--database", not_db.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let out = run_gluemap(&["match", "--database", dir.path().join("missing.db").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn features_and_match_feed_pycolmaps_mapper() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    let names = ["0003.jpg", "0004.jpg", "0005.jpg", "0006.jpg"];
    for n in names {
        std::fs::copy(fountain(n), images.join(n)).unwrap();
    }
    let db = dir.path().join("db.db");
    let (db_s, img_s) = (db.to_str().unwrap(), images.to_str().unwrap());
    let out = run_gluemap(&[
        "features",
        "--images",
        img_s,
        "--database",
        db_s,
        "--max-image-size",
        "768",
        "--max-num-features",
        "4096",
    ]);
    assert_eq!(out.status.code(), Some(0));
    assert_consistent(&db, &names);
    let out = run_gluemap(&["match", "--database", db_s, "--pairs", "exhaustive", "--seed", "1"]);
    assert_eq!(out.status.code(), Some(0));
    {
        let d = Database::open_read_only(&db).unwrap();
        assert_eq!(d.num_matched_image_pairs().unwrap(), 6);
        assert_eq!(d.num_verified_image_pairs().unwrap(), 6);
        // Neighbouring fountain views share hundreds of verified matches.
        let ids: Vec<u32> = {
            let mut r = d.read_all_images().unwrap();
            r.sort_by_key(|r| r.name.clone());
            r.into_iter().map(|r| r.image_id).collect()
        };
        let stats = d.read_two_view_geometry_stats().unwrap();
        let (n, _) = stats[&pair_id_from_image_ids(ids[0], ids[1])];
        assert!(n >= 100, "0003-0004: {n} inliers");
    }
    // A rerun skips every pair.
    let before = Database::open_read_only(&db).unwrap().num_inlier_matches().unwrap();
    assert_eq!(run_gluemap(&["match", "--database", db_s]).status.code(), Some(0));
    assert_eq!(Database::open_read_only(&db).unwrap().num_inlier_matches().unwrap(), before);

    let Some(python) = require_pycolmap("features_and_match_feed_pycolmaps_mapper") else { return };
    let out_dir = dir.path().join("sparse");
    std::fs::create_dir_all(&out_dir).unwrap();
    let stdout = run_python(&python, &python_script("db_map.py"), &[db_s, img_s, out_dir.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap_or("{}")).unwrap();
    let best = v["models"].as_object().map(|m| m.values().filter_map(|x| x.as_u64()).max().unwrap_or(0)).unwrap_or(0);
    assert_eq!(best, 4, "pycolmap's incremental mapper on our database: {stdout}");
}

/// All matches of a database, by pair id.
fn all_matches(db: &Path) -> std::collections::BTreeMap<u64, Vec<[u32; 2]>> {
    let d = Database::open_read_only(db).unwrap();
    let mut rows = d.read_all_images().unwrap();
    rows.sort_by_key(|r| r.image_id);
    let mut out = std::collections::BTreeMap::new();
    for (k, a) in rows.iter().enumerate() {
        for b in &rows[k + 1..] {
            let m = d.read_matches(a.image_id, b.image_id).unwrap().expect("every pair was matched");
            out.insert(pair_id_from_image_ids(a.image_id, b.image_id), m.0);
        }
    }
    out
}

/// `gluemap match --search ivf` on four fountain-P11 images: with the default lists and probes it
/// finds ≥ 97 % of the exact matcher's matches and verifies the same pairs; probing every list
/// (4 lists of ~1000 descriptors) gives the exact matches themselves; the log names the search;
/// `GLUEMAP_MATCHING_KERNEL=avx2` runs the AVX2 kernel with the exact matches, and an unknown
/// name is warned about once; zero probes is a usage error (exit 2) that leaves the database as
/// it was.
#[test]
fn ivf_search_finds_nearly_all_exact_matches_and_all_of_them_when_every_list_is_probed() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    for n in ["0003.jpg", "0004.jpg", "0005.jpg", "0006.jpg"] {
        std::fs::copy(fountain(n), images.join(n)).unwrap();
    }
    let features = dir.path().join("features.db");
    let out = run_gluemap(&[
        "features",
        "--images",
        images.to_str().unwrap(),
        "--database",
        features.to_str().unwrap(),
        "--max-image-size",
        "768",
        "--max-num-features",
        "4096",
    ]);
    assert_eq!(out.status.code(), Some(0));
    let matched = |name: &str, extra: &[&str]| -> (PathBuf, String) {
        let db = dir.path().join(name);
        std::fs::copy(&features, &db).unwrap();
        let mut args = vec!["match", "--database", db.to_str().unwrap(), "--seed", "1"];
        args.extend_from_slice(extra);
        let out = run_gluemap(&args);
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert_eq!(out.status.code(), Some(0), "{err}");
        (db, err)
    };
    let (exact_db, exact_log) = matched("exact.db", &[]);
    let (ivf_db, ivf_log) = matched("ivf.db", &["--search", "ivf"]);
    let (all_db, _) = matched("all.db", &["--search", "ivf", "--ivf-list-size", "1000", "--ivf-probes", "64"]);
    assert!(exact_log.contains("exact search"), "{exact_log}");
    assert!(ivf_log.contains("ivf (") && ivf_log.contains("10 probes"), "{ivf_log}");
    let (exact, ivf) = (all_matches(&exact_db), all_matches(&ivf_db));
    let (mut total, mut common, mut found) = (0, 0, 0);
    for (pair, e) in &exact {
        let set: std::collections::HashSet<&[u32; 2]> = e.iter().collect();
        total += e.len();
        found += ivf[pair].len();
        common += ivf[pair].iter().filter(|m| set.contains(m)).count();
    }
    assert!(total > 2000, "{total} exact matches");
    assert!(common as f64 >= 0.97 * total as f64, "ivf found {common} of {total} exact matches");
    assert!(found as f64 <= 1.02 * total as f64, "ivf: {found} matches against {total} exact");
    let verified = |db: &Path| Database::open_read_only(db).unwrap().num_verified_image_pairs().unwrap();
    assert_eq!((verified(&exact_db), verified(&ivf_db)), (6, 6));
    assert_eq!(all_matches(&all_db), exact, "probing every list must give the exact matches");
    // GLUEMAP_MATCHING_KERNEL forces a kernel the CPU has (the log names it; the matches are the
    // exact ones); a name it does not know is reported once and the fastest kernel runs.
    if std::is_x86_feature_detected!("avx2") {
        let forced = |name: &str, value: &str| -> (PathBuf, String) {
            let db = dir.path().join(name);
            std::fs::copy(&features, &db).unwrap();
            let out = std::process::Command::new(gluemap_tests::gluemap_binary())
                .args(["match", "--database", db.to_str().unwrap(), "--seed", "1"])
                .env("GLUEMAP_MATCHING_KERNEL", value)
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&out.stderr).into_owned();
            assert_eq!(out.status.code(), Some(0), "{err}");
            (db, err)
        };
        let (avx2_db, log) = forced("avx2.db", "avx2");
        assert!(log.contains("with the Avx2 descriptor kernel"), "{log}");
        assert_eq!(all_matches(&avx2_db), exact, "the AVX2 kernel gave other matches");
        let (_, log) = forced("bogus.db", "sse9");
        assert_eq!(log.matches("GLUEMAP_MATCHING_KERNEL=sse9").count(), 1, "{log}");
        assert!(log.contains("known kernels are amx, avx512vnni, avx2, scalar"), "{log}");
    }
    // A usage error leaves the features database untouched.
    let before = std::fs::read(&features).unwrap();
    let out = run_gluemap(&["match", "--database", features.to_str().unwrap(), "--search", "ivf", "--ivf-probes", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("ivf_num_probes = 0"));
    assert_eq!(std::fs::read(&features).unwrap(), before);
}

/// A COLMAP 4 database whose descriptors are not SIFT (here ALIKED, `descriptors.type = 1`) is
/// refused by `match` with exit 2 and a message naming the database, the image and the type;
/// nothing is matched.
#[test]
fn match_refuses_descriptors_it_cannot_match() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    for n in ["0003.jpg", "0004.jpg"] {
        std::fs::copy(fountain(n), images.join(n)).unwrap();
    }
    let db = dir.path().join("db.db");
    let (db_s, img_s) = (db.to_str().unwrap(), images.to_str().unwrap());
    let args =
        ["features", "--images", img_s, "--database", db_s, "--max-image-size", "384", "--max-num-features", "512"];
    assert_eq!(run_gluemap(&args).status.code(), Some(0));
    {
        let conn = rusqlite::Connection::open(&db).unwrap();
        conn.execute("UPDATE descriptors SET type = 1 WHERE image_id = (SELECT MIN(image_id) FROM descriptors)", [])
            .unwrap();
    }
    let out = run_gluemap(&["match", "--database", db_s, "--pairs", "exhaustive"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("AlikedN16Rot descriptors") && err.contains("descriptors.type = 1") && err.contains(db_s),
        "{err}"
    );
    let d = Database::open_read_only(&db).unwrap();
    assert_eq!(d.num_matched_image_pairs().unwrap(), 0);
}
