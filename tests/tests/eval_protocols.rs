//! Integration tests of `gluemap_core::eval` on the real ground-truth scenes
//! (`../shared/data/*/gt`) and a synthetic one:
//!
//! * every GT model evaluated against itself scores AUC 100 under all three protocols, and with
//!   one camera turned by 2° the closed-form COLMAP AUC of that error pattern (a check that can fail);
//! * perturbed models (seeded rotation and centre noise, a global similarity, some images
//!   unregistered) give the same AUCs (to 0.01), pair counts, medians and ATE as the independent
//!   numpy implementation `tests/python/eval_reference.py`.
//!
//! The GT `images.txt` files are read with a minimal test-local parser (the real COLMAP text
//! reader lives in gluemap-interop), and the estimates are written with a minimal test-local
//! writer (`images.txt` only, which is all the reference script reads).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use gluemap_core::eval::{evaluate, EvalReport, Protocol};
use gluemap_core::scene::{Camera, CameraModelId, Image, Reconstruction, Rigid3, Sim3};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

const THRESHOLDS: [f64; 5] = [1.0, 3.0, 5.0, 10.0, 30.0];

/// `(image_id, name, cam_from_world)` of every image in a COLMAP `images.txt`.
fn parse_images_txt(path: &Path) -> Vec<(u32, String, Rigid3)> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let line = lines[i].trim();
        if line.is_empty() || line.starts_with('#') {
            i += 1;
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        assert!(f.len() >= 10, "{}:{}: expected 10 fields, got {}", path.display(), i + 1, f.len());
        let num = |k: usize| -> f64 {
            f[k].parse().unwrap_or_else(|e| panic!("{}:{}: field {k} '{}': {e}", path.display(), i + 1, f[k]))
        };
        let id: u32 = f[0].parse().unwrap_or_else(|e| panic!("{}:{}: image id: {e}", path.display(), i + 1));
        let pose = Rigid3::from_colmap([num(1), num(2), num(3), num(4)], [num(5), num(6), num(7)]);
        out.push((id, f[9].to_string(), pose));
        i += 2; // the POINTS2D line
    }
    out
}

/// True when every rig in `rigs.txt` (if any) has a single sensor, so that an image's pose in
/// `images.txt` is its cam_from_world.
fn rigs_are_trivial(dir: &Path) -> bool {
    let Ok(text) = std::fs::read_to_string(dir.join("rigs.txt")) else { return true };
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .all(|l| l.split_whitespace().nth(1) == Some("1"))
}

/// A reconstruction with one camera and trivial rigs/frames; `None` poses are unregistered.
fn build(images: &[(u32, String, Option<Rigid3>)]) -> Reconstruction {
    let mut rec = Reconstruction::new();
    rec.cameras.insert(1, Camera::new(1, CameraModelId::Pinhole, 1000.0, 1000, 800));
    for (id, name, pose) in images {
        let image = Image { image_id: *id, name: name.clone(), camera_id: 1, frame_id: 0, points2d: vec![] };
        rec.add_image_with_trivial_frame(image, *pose);
    }
    rec
}

/// Writes the registered images of `rec` as a COLMAP `images.txt` into `dir`.
fn write_images_txt(rec: &Reconstruction, dir: &Path) {
    let mut s =
        String::from("# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n# POINTS2D[] as (X, Y, POINT3D_ID)\n");
    for image in rec.images.values() {
        let Some(p) = rec.cam_from_world(image.image_id) else { continue };
        let [qw, qx, qy, qz] = p.quat_wxyz();
        let [tx, ty, tz] = p.translation_array();
        writeln!(s, "{} {qw} {qx} {qy} {qz} {tx} {ty} {tz} {} {}\n", image.image_id, image.camera_id, image.name)
            .unwrap();
    }
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("images.txt"), s).unwrap();
}

/// A scene: name, GT model directory, `(image_id, name, cam_from_world)` of its images.
type Scene = (String, std::path::PathBuf, Vec<(u32, String, Rigid3)>);

/// The GT scenes as `(name, GT model dir, images)`, plus a synthetic ring scene written to
/// `tmp` so the tests always have data.
fn scenes(tmp: &Path) -> Vec<Scene> {
    let mut out = Vec::new();
    for (name, dir) in gluemap_tests::require_gt_scenes("eval_protocols") {
        if !dir.join("images.txt").exists() {
            eprintln!("{name}: no images.txt in {}, skipped", dir.display());
            continue;
        }
        if !rigs_are_trivial(&dir) {
            eprintln!("{name}: non-trivial rigs, skipped (the test-local parser reads images.txt only)");
            continue;
        }
        let images = parse_images_txt(&dir.join("images.txt"));
        out.push((name, dir, images));
    }
    if out.is_empty() {
        assert!(!gluemap_tests::under_ci(), "no usable GT scene under CI");
        eprintln!(
            "no GT scenes under {}; only the synthetic scene is used",
            gluemap_tests::shared_data_dir().display()
        );
    }
    let synthetic: Vec<(u32, String, Rigid3)> = (0..14)
        .map(|k| {
            let a = k as f64 * 0.45;
            let r = UnitQuaternion::from_euler_angles(0.1 * (k % 3) as f64, -a, 0.03 * k as f64);
            let c = Vector3::new(6.0 * a.sin(), 0.4 * (k as f64).sin(), -6.0 * a.cos());
            (k + 1, format!("synthetic/{k:03}.png"), Rigid3::new(r, -(r * c)))
        })
        .collect();
    let dir = tmp.join("synthetic_gt");
    write_images_txt(&build(&synthetic.iter().map(|(i, n, p)| (*i, n.clone(), Some(*p))).collect::<Vec<_>>()), &dir);
    out.push(("synthetic".into(), dir, synthetic));
    out
}

fn random_unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let n = v.norm();
        if n > 0.1 && n <= 1.0 {
            return v / n;
        }
    }
}

/// The GT with seeded noise: each camera is rotated by up to `max_rot_deg` about a random axis
/// and moved by up to `centre_noise` (a fraction of the scene's extent); every `drop_every`-th
/// image (by id order, offset by the seed) is left unregistered; then a global similarity.
fn perturb(
    gt: &[(u32, String, Rigid3)],
    seed: u64,
    max_rot_deg: f64,
    centre_noise: f64,
    drop_every: usize,
) -> Reconstruction {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centres: Vec<_> = gt.iter().map(|(_, _, p)| p.center()).collect();
    let mean = centres.iter().sum::<Vector3<f64>>() / centres.len() as f64;
    let extent = centres.iter().map(|c| (c - mean).norm()).fold(0.0, f64::max);
    let global = Sim3 {
        scale: rng.random_range(0.2..5.0),
        rotation: UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(random_unit(&mut rng)),
            rng.random_range(0.0..3.0),
        ),
        translation: Vector3::new(
            rng.random_range(-50.0..50.0),
            rng.random_range(-50.0..50.0),
            rng.random_range(-50.0..50.0),
        ),
    };
    let offset = (seed as usize) % drop_every;
    let images: Vec<(u32, String, Option<Rigid3>)> = gt
        .iter()
        .enumerate()
        .map(|(k, (id, name, p))| {
            if k % drop_every == offset {
                return (*id + 1000, name.clone(), None);
            }
            let axis = nalgebra::Unit::new_normalize(random_unit(&mut rng));
            let d = UnitQuaternion::from_axis_angle(&axis, rng.random_range(0.0..max_rot_deg).to_radians());
            let r = d * p.rotation;
            let c = p.center() + random_unit(&mut rng) * rng.random_range(0.0..centre_noise) * extent;
            let noisy = Rigid3::new(r, -(r * c));
            // Other ids than the GT: matching must go by name.
            (*id + 1000, name.clone(), Some(global.transform_cam_from_world(&noisy)))
        })
        .collect();
    build(&images)
}

fn reports(gt: &Reconstruction, est: &Reconstruction) -> Vec<EvalReport> {
    Protocol::ALL.iter().map(|&p| evaluate(gt, est, p, &THRESHOLDS).unwrap_or_else(|e| panic!("{p}: {e}"))).collect()
}

/// Unordered GT pairs whose camera centres coincide (up to rounding).
fn zero_baseline_pairs(images: &[(u32, String, Rigid3)]) -> usize {
    let c: Vec<_> = images.iter().map(|(_, _, p)| p.center()).collect();
    let mut n = 0;
    for i in 0..c.len() {
        for j in i + 1..c.len() {
            n += usize::from((c[i] - c[j]).norm() <= 1e-9 * c[i].norm().max(c[j].norm()).max(1e-300));
        }
    }
    n
}

#[test]
fn gt_against_itself_scores_100_and_one_turned_camera_its_closed_form() {
    let tmp = tempfile::tempdir().unwrap();
    let scenes = scenes(tmp.path());
    for (name, _, images) in &scenes {
        let gt = build(&images.iter().map(|(i, n, p)| (*i, n.clone(), Some(*p))).collect::<Vec<_>>());
        let zero = zero_baseline_pairs(images);
        for r in reports(&gt, &gt) {
            assert_eq!((r.registered, r.total), (images.len(), images.len()), "{name}");
            // VGGT's translation angle is undefined for a zero baseline: its `t / (‖t‖ + 1e-15)`
            // turns the rounding noise of two identical camera centres (templeSparseRing has
            // one such pair) into an arbitrary direction. Those pairs may fail; all others pass.
            let floor =
                if r.protocol == Protocol::Vggt { 100.0 * (r.n_pairs - zero) as f64 / r.n_pairs as f64 } else { 100.0 };
            for &(t, a) in &r.auc {
                assert!(a <= 100.0 + 1e-9 && a >= floor - 1e-6, "{name} {}: AUC@{t} = {a} (floor {floor})", r.protocol);
            }
            let ate = r.ate.as_ref().unwrap_or_else(|| panic!("{name}: no ATE: {:?}", r.ate_error));
            assert!(ate.position_rmse < 1e-9 && ate.rotation_rmse_deg < 1e-6, "{name}: {ate:?}");
            assert!(r.to_string().contains(&format!("{0}/{0} images registered", images.len())));
        }
        if zero > 0 {
            eprintln!("{name}: {zero} GT pair(s) with a zero baseline");
        }
        one_camera_turned_scores_the_closed_form(name, images);
    }
}

/// A check that can fail: the GT with one camera `k` turned by θ = 2° about an axis (its centre
/// kept). Under COLMAP's protocol every pair with `k` then has rotation error exactly θ and a
/// translation-direction error of at most θ (`t₂₁ = R₂(c₁ − c₂)` turns only when `k` is the second
/// camera), so its error is θ, and every other pair's is 0. With `P` pairs, `m = N − 1` of them at
/// θ, COLMAP's trapezoidal AUC of the recall curve is, in closed form,
/// `(P − m) / P` for `t < θ` and `(θ · (2P − 2m + 1) / (2P) + t − θ) / t` for `t ≥ θ`.
/// `k` is the camera farthest from its nearest neighbour (no zero-baseline pair involves it).
fn one_camera_turned_scores_the_closed_form(name: &str, images: &[(u32, String, Rigid3)]) {
    let centres: Vec<_> = images.iter().map(|(_, _, p)| p.center()).collect();
    let isolation = |i: usize| {
        (0..centres.len()).filter(|&j| j != i).map(|j| (centres[i] - centres[j]).norm()).fold(f64::INFINITY, f64::min)
    };
    let k = (0..centres.len()).max_by(|&a, &b| isolation(a).total_cmp(&isolation(b))).unwrap();
    let theta = 2.0f64;
    let turn = UnitQuaternion::from_axis_angle(
        &nalgebra::Unit::new_normalize(Vector3::new(0.3, -1.0, 0.5)),
        theta.to_radians(),
    );
    let turned: Vec<(u32, String, Option<Rigid3>)> = images
        .iter()
        .enumerate()
        .map(|(i, (id, n, p))| {
            let p = if i == k {
                let r = turn * p.rotation;
                Rigid3::new(r, -(r * p.center()))
            } else {
                *p
            };
            (*id, n.clone(), Some(p))
        })
        .collect();
    let gt = build(&images.iter().map(|(i, n, p)| (*i, n.clone(), Some(*p))).collect::<Vec<_>>());
    let r = evaluate(&gt, &build(&turned), Protocol::Colmap, &THRESHOLDS).unwrap();
    let n = images.len() as f64;
    let (pairs, m) = (n * (n - 1.0) / 2.0, n - 1.0);
    assert_eq!(r.n_pairs as f64, pairs, "{name}");
    for &(t, a) in &r.auc {
        let expected = if t < theta {
            100.0 * (pairs - m) / pairs
        } else {
            100.0 * (theta * (2.0 * pairs - 2.0 * m + 1.0) / (2.0 * pairs) + t - theta) / t
        };
        assert!(
            (a - expected).abs() < 1e-6,
            "{name}, camera {k} turned by {theta}°: AUC@{t} = {a}, closed form {expected}"
        );
    }
}

/// Compares one protocol's report with the reference script's numbers; returns the largest
/// AUC difference.
fn compare(scene: &str, r: &EvalReport, py: &Value) -> f64 {
    let mut worst: f64 = 0.0;
    let p = r.protocol.name();
    let ctx = format!("{scene} {p}");
    assert_eq!(py["registered"].as_u64(), Some(r.registered as u64), "{ctx}: registered");
    assert_eq!(py["total"].as_u64(), Some(r.total as u64), "{ctx}: total");
    assert_eq!(py["n_pairs"].as_u64(), Some(r.n_pairs as u64), "{ctx}: n_pairs");
    let ours = r.to_json();
    for &(t, a) in &r.auc {
        let key = gluemap_core::eval::report::threshold_key(t);
        let theirs = py["auc"][&key].as_f64().unwrap_or_else(|| panic!("{ctx}: no AUC@{key} from python: {py}"));
        assert!((a - theirs).abs() < 0.01, "{ctx}: AUC@{key} ours {a} vs reference {theirs}");
        worst = worst.max((a - theirs).abs());
        assert_eq!(ours["auc"][&key].as_f64(), Some(a));
    }
    for (field, ours) in [
        ("median_rotation_error_deg", r.median_rotation_error_deg),
        ("median_translation_error_deg", r.median_translation_error_deg),
    ] {
        let theirs = py[field].as_f64().unwrap_or_else(|| panic!("{ctx}: no {field}"));
        let ours = ours.unwrap_or_else(|| panic!("{ctx}: no {field}"));
        assert!((ours - theirs).abs() < 1e-4, "{ctx}: {field} ours {ours} vs reference {theirs}");
    }
    worst
}

#[test]
fn perturbed_models_match_the_independent_reference() {
    let Some(python) =
        gluemap_tests::require_pycolmap("eval_protocols::perturbed_models_match_the_independent_reference")
    else {
        return;
    };
    let script = gluemap_tests::python_script("eval_reference.py");
    let tmp = tempfile::tempdir().unwrap();
    let scenes = scenes(tmp.path());
    let thresholds = THRESHOLDS.iter().map(|t| format!("{t}")).collect::<Vec<_>>().join(",");
    let mut checked = 0;
    let mut spread = BTreeMap::new();
    let mut worst = BTreeMap::new();
    for (k, (name, gt_dir, images)) in scenes.iter().enumerate() {
        let gt = build(&images.iter().map(|(i, n, p)| (*i, n.clone(), Some(*p))).collect::<Vec<_>>());
        // Two noise levels per scene: mild (AUC@1..5 in between 0 and 100) and strong.
        for (level, (max_rot, centre, drop_every)) in [(3.0, 0.01, 7), (12.0, 0.05, 4)].into_iter().enumerate() {
            let est = perturb(images, 1000 + 10 * k as u64 + level as u64, max_rot, centre, drop_every);
            let est_dir = tmp.path().join(format!("{name}_est{level}"));
            write_images_txt(&est, &est_dir);
            let out = gluemap_tests::run_python(
                &python,
                &script,
                &[gt_dir.to_str().unwrap(), est_dir.to_str().unwrap(), "--thresholds", &thresholds],
            );
            let py: Value = serde_json::from_str(out.trim())
                .unwrap_or_else(|e| panic!("{name}: bad JSON from python ({e}): {out}"));
            let ours = reports(&gt, &est);
            assert!(ours[0].registered < ours[0].total, "{name}: the perturbation must unregister some images");
            for r in &ours {
                let d = compare(name, r, &py[r.protocol.name()]);
                let w = worst.entry(r.protocol.name()).or_insert(0.0f64);
                *w = w.max(d);
                // AUC@3 for the mild level, AUC@30 for the strong one.
                let at = if level == 0 { 3.0 } else { 30.0 };
                spread.entry((r.protocol.name(), level)).or_insert_with(Vec::new).push(r.auc_at(at).unwrap());
            }
            // ATE against the reference's Umeyama.
            let ate = ours[0].ate.as_ref().unwrap_or_else(|| panic!("{name}: no ATE: {:?}", ours[0].ate_error));
            let pa = &py["ate"];
            assert_eq!(pa["n_images"].as_u64(), Some(ate.n_images as u64), "{name}: ATE n_images");
            for (field, ours) in [
                ("position_rmse", ate.position_rmse),
                ("position_mean", ate.position_mean),
                ("position_median", ate.position_median),
                ("rotation_rmse_deg", ate.rotation_rmse_deg),
                ("rotation_median_deg", ate.rotation_median_deg),
            ] {
                let theirs = pa[field].as_f64().unwrap_or_else(|| panic!("{name}: no ATE {field}"));
                assert!(
                    (ours - theirs).abs() <= 1e-6 * theirs.abs().max(1e-3),
                    "{name}: ATE {field} ours {ours} vs reference {theirs}"
                );
            }
            assert!((ate.gt_from_est.scale - pa["scale"].as_f64().unwrap()).abs() < 1e-9 * ate.gt_from_est.scale);
            checked += 1;
        }
    }
    assert!(checked >= 2, "nothing was compared");
    eprintln!("{checked} perturbed models compared; largest AUC difference per protocol: {worst:?}");
    // The perturbations must exercise the AUCs away from 0 and 100, or the comparison is weak.
    for ((p, level), aucs) in &spread {
        let mean = aucs.iter().sum::<f64>() / aucs.len() as f64;
        eprintln!("{p} level {level}: mean AUC@{} over scenes {mean:.2}", if *level == 0 { 3 } else { 30 });
        assert!(mean > 5.0 && mean < 95.0, "{p} level {level}: mean AUC {mean} is degenerate");
    }
}

#[test]
fn json_and_display_of_a_real_evaluation() {
    let tmp = tempfile::tempdir().unwrap();
    let scenes = scenes(tmp.path());
    let (name, _, images) = &scenes[0];
    let gt = build(&images.iter().map(|(i, n, p)| (*i, n.clone(), Some(*p))).collect::<Vec<_>>());
    let est = perturb(images, 5, 3.0, 0.01, 3);
    let r = evaluate(&gt, &est, Protocol::default(), &[1.0, 3.0, 5.0]).unwrap();
    // The ordered text parses back to the same document (numbers to within parsing rounding).
    let v: Value = serde_json::from_str(&r.to_json_string()).unwrap();
    let j = r.to_json();
    assert_eq!(v.as_object().unwrap().keys().collect::<Vec<_>>(), j.as_object().unwrap().keys().collect::<Vec<_>>());
    for key in ["registered", "total", "protocol", "n_pairs"] {
        assert_eq!(v[key], j[key], "{key}");
    }
    for (k, a) in j["auc"].as_object().unwrap() {
        assert!((v["auc"][k].as_f64().unwrap() - a.as_f64().unwrap()).abs() < 1e-12);
    }
    let text = r.to_json_string();
    assert!(
        text.starts_with(&format!(r#"{{"registered":{},"total":{},"auc":{{"1":"#, r.registered, r.total)),
        "{name}: {text}"
    );
    assert!(text.contains(r#","protocol":"colmap","#), "{text}");
    let keys: Vec<&String> = v["auc"].as_object().unwrap().keys().collect();
    assert_eq!(keys, ["1", "3", "5"]);
    assert!(r.to_string().contains(&format!("{}/{} images registered", r.registered, r.total)));
}
