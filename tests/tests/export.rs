//! `gluemap export --format nerfstudio` on the bundled turntable's ground truth: every point
//! projected the way nerfstudio does it (OpenGL camera-to-world from `transform_matrix`, in
//! the world re-oriented by `applied_transform`, pinhole `fl_x, fl_y, cx, cy`) lands on the
//! pixel COLMAP's own projection gives; bad input exits 2 and writes nothing.

use gluemap_core::scene::CameraModelId;
use gluemap_interop::model::read_model;
use gluemap_tests::{repo_root, run_gluemap};
use nalgebra::{Matrix3, Matrix4, Vector3};

fn matrix(v: &serde_json::Value, rows: usize) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    for r in 0..rows {
        for c in 0..4 {
            m[(r, c)] = v[r][c].as_f64().unwrap();
        }
    }
    m
}

#[test]
fn nerfstudio_export_projects_like_colmap() {
    let gt = repo_root().join("examples").join("turntable").join("gt");
    let images = repo_root().join("examples").join("turntable").join("images");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ns");
    let o = run_gluemap(&[
        "export",
        "--input",
        gt.to_str().unwrap(),
        "--format",
        "nerfstudio",
        "--output",
        out.to_str().unwrap(),
        "--images",
        images.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("transforms.json")).unwrap()).unwrap();
    let rec = read_model(&gt).unwrap();
    let cam = rec.cameras.values().next().unwrap();
    assert_eq!(cam.model, CameraModelId::Pinhole);
    assert_eq!(doc["camera_model"], "OPENCV");
    let frames = doc["frames"].as_array().unwrap();
    assert_eq!(frames.len(), rec.registered_image_ids().len());
    let applied = matrix(&doc["applied_transform"], 3);
    let (fx, fy, cx, cy) = (
        doc["fl_x"].as_f64().unwrap(),
        doc["fl_y"].as_f64().unwrap(),
        doc["cx"].as_f64().unwrap(),
        doc["cy"].as_f64().unwrap(),
    );
    let a: Matrix3<f64> = applied.fixed_view::<3, 3>(0, 0).into();
    let points = [Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.3, -0.2, 0.1), Vector3::new(-0.25, 0.15, -0.3)];
    let mut checked = 0;
    for f in frames {
        let id = f["colmap_im_id"].as_u64().unwrap() as u32;
        let name = f["file_path"].as_str().unwrap();
        assert_eq!(name, format!("images/{}", rec.images[&id].name));
        assert!(out.join(name).exists(), "{name} reachable through the images link");
        let c2w = matrix(&f["transform_matrix"], 4);
        let w2c = c2w.try_inverse().unwrap();
        let pose = rec.cam_from_world(id).unwrap();
        for x in &points {
            // nerfstudio: camera looks down −z, +y up.
            let p = w2c * (a * x).push(1.0);
            let ns = (fx * p.x / -p.z + cx, fy * -p.y / -p.z + cy);
            let colmap = cam.img_from_cam(&(pose.rotation * x + pose.translation)).unwrap();
            assert!(
                (ns.0 - colmap.x).abs() < 1e-9 && (ns.1 - colmap.y).abs() < 1e-9,
                "image {id}: {ns:?} vs {colmap:?}"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 3 * frames.len());

    // Bad input: exit 2, nothing written.
    let missing = tmp.path().join("missing");
    let out2 = tmp.path().join("ns2");
    let o = run_gluemap(&[
        "export",
        "--input",
        missing.to_str().unwrap(),
        "--format",
        "nerfstudio",
        "--output",
        out2.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(!out2.exists());
}

/// `--format undistorted` on the turntable GT (PINHOLE: sizes and parameters unchanged, every
/// registered image written); without `--images` it is a usage error (exit 2).
#[test]
fn undistorted_export_writes_images_and_model() {
    let gt = repo_root().join("examples").join("turntable").join("gt");
    let images = repo_root().join("examples").join("turntable").join("images");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("und");
    let args = |with_images: bool| {
        let mut v = vec![
            "export".to_string(),
            "--input".into(),
            gt.display().to_string(),
            "--format".into(),
            "undistorted".into(),
            "--output".into(),
            out.display().to_string(),
        ];
        if with_images {
            v.extend(["--images".to_string(), images.display().to_string()]);
        }
        v
    };
    let refused = args(false);
    let o = run_gluemap(&refused.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("needs --images"));
    assert!(!out.exists());
    let ok = args(true);
    let o = run_gluemap(&ok.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = read_model(&gt).unwrap();
    let und = read_model(&out.join("sparse")).unwrap();
    let (c, u) = (rec.cameras.values().next().unwrap(), und.cameras.values().next().unwrap());
    assert_eq!((u.model, u.width, u.height, &u.params), (CameraModelId::Pinhole, c.width, c.height, &c.params));
    for id in rec.registered_image_ids() {
        assert!(out.join("images").join(&rec.images[&id].name).is_file());
    }
}
