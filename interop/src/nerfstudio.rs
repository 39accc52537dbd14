//! Export of a model as nerfstudio's `transforms.json` (what `ns-process-data` writes from a
//! COLMAP model and nerfstudio's `nerfstudio-data` dataparser, gsplat's and splatfacto's
//! loaders read). Follows `nerfstudio/process_data/colmap_utils.py` (`colmap_to_json`,
//! `parse_colmap_camera_params`, `create_ply_from_colmap`) at nerfstudio commit `000e344a`:
//!
//! * **Poses**: per registered image, `c2w = (cam_from_world)⁻¹` as a 4 × 4 matrix; its columns
//!   1 and 2 negated (OpenCV camera axes right-down-forward → OpenGL right-up-back); then the
//!   world re-oriented by the `applied_transform` `A = [[1,0,0,0],[0,0,1,0],[0,−1,0,0]]`
//!   (`c2w ← A₄ c2w`: rows 0, 2, −1), which nerfstudio applies so that COLMAP's usual "−y up"
//!   becomes "+z up". `applied_transform` is written so consumers can undo it.
//! * **Intrinsics**: `w, h, fl_x, fl_y, cx, cy` plus the distortion keys nerfstudio's
//!   `camera_model` needs: `OPENCV` (`k1, k2, p1, p2`) for SIMPLE_PINHOLE, PINHOLE,
//!   SIMPLE_RADIAL, RADIAL, OPENCV; `OPENCV_FISHEYE` (`k1…k4`) for OPENCV_FISHEYE,
//!   SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE. FULL_OPENCV and THIN_PRISM_FISHEYE are refused (as
//!   nerfstudio does). Pixel convention: COLMAP's (centre of the top-left pixel at (0.5, 0.5)),
//!   which is also nerfstudio's for `cx, cy`, so no shift.
//! * One camera: its intrinsics at the top level (nerfstudio's single-camera mode); several:
//!   per frame. (nerfstudio uses the top level only when the one camera has id 1; any single
//!   camera is the same case.)
//! * **Frames**: `file_path = "images/<name>"`, `transform_matrix`, `colmap_im_id`, by ascending
//!   image id; `ply_file_path = "sparse_pc.ply"`: the 3D points with `A` applied (binary PLY;
//!   nerfstudio writes ASCII, its readers take both).

use std::path::{Path, PathBuf};

use gluemap_core::scene::{Camera, CameraModelId, ImageId, Reconstruction};
use nalgebra::{Matrix3, Matrix4};

use crate::ply::{write_points_ply, PlyError};

#[derive(Debug, thiserror::Error)]
pub enum NerfstudioError {
    #[error("camera {camera_id}: nerfstudio has no camera model for COLMAP's {model} (it reads the OPENCV and OPENCV_FISHEYE families)")]
    UnsupportedCamera { camera_id: u32, model: &'static str },
    #[error("the model has no registered image")]
    Empty,
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    #[error(transparent)]
    Ply(#[from] PlyError),
}

/// nerfstudio's `applied_transform` (3 × 4 in the file; the rotation part here).
pub fn applied_transform() -> Matrix3<f64> {
    Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0)
}

/// The `transform_matrix` of an image: OpenGL camera-to-world in the re-oriented world.
pub fn transform_matrix(rec: &Reconstruction, image_id: ImageId) -> Option<Matrix4<f64>> {
    let cam_from_world = rec.cam_from_world(image_id)?;
    let world_from_cam = cam_from_world.inverse();
    let mut c2w = Matrix4::identity();
    c2w.fixed_view_mut::<3, 3>(0, 0).copy_from(&world_from_cam.rotation.to_rotation_matrix().into_inner());
    c2w.fixed_view_mut::<3, 1>(0, 3).copy_from(&world_from_cam.translation);
    for r in 0..3 {
        c2w[(r, 1)] = -c2w[(r, 1)];
        c2w[(r, 2)] = -c2w[(r, 2)];
    }
    let mut a4 = Matrix4::identity();
    a4.fixed_view_mut::<3, 3>(0, 0).copy_from(&applied_transform());
    Some(a4 * c2w)
}

/// The intrinsics keys of one camera (`parse_colmap_camera_params`).
pub fn camera_params(cam: &Camera) -> Result<serde_json::Map<String, serde_json::Value>, NerfstudioError> {
    use CameraModelId as M;
    let p = &cam.params;
    let mut out = serde_json::Map::new();
    out.insert("w".into(), cam.width.into());
    out.insert("h".into(), cam.height.into());
    // (fl_x, fl_y, cx, cy, distortion keys and values, nerfstudio camera model)
    let (fx, fy, cx, cy, dist, model): (f64, f64, f64, f64, Vec<(&str, f64)>, &str) = match cam.model {
        M::SimplePinhole => {
            (p[0], p[0], p[1], p[2], vec![("k1", 0.0), ("k2", 0.0), ("p1", 0.0), ("p2", 0.0)], "OPENCV")
        }
        M::Pinhole => (p[0], p[1], p[2], p[3], vec![("k1", 0.0), ("k2", 0.0), ("p1", 0.0), ("p2", 0.0)], "OPENCV"),
        M::SimpleRadial => {
            (p[0], p[0], p[1], p[2], vec![("k1", p[3]), ("k2", 0.0), ("p1", 0.0), ("p2", 0.0)], "OPENCV")
        }
        M::Radial => (p[0], p[0], p[1], p[2], vec![("k1", p[3]), ("k2", p[4]), ("p1", 0.0), ("p2", 0.0)], "OPENCV"),
        M::OpenCv => (p[0], p[1], p[2], p[3], vec![("k1", p[4]), ("k2", p[5]), ("p1", p[6]), ("p2", p[7])], "OPENCV"),
        M::OpenCvFisheye => {
            (p[0], p[1], p[2], p[3], vec![("k1", p[4]), ("k2", p[5]), ("k3", p[6]), ("k4", p[7])], "OPENCV_FISHEYE")
        }
        M::SimpleRadialFisheye => {
            (p[0], p[0], p[1], p[2], vec![("k1", p[3]), ("k2", 0.0), ("k3", 0.0), ("k4", 0.0)], "OPENCV_FISHEYE")
        }
        M::RadialFisheye => {
            (p[0], p[0], p[1], p[2], vec![("k1", p[3]), ("k2", p[4]), ("k3", 0.0), ("k4", 0.0)], "OPENCV_FISHEYE")
        }
        M::FullOpenCv | M::ThinPrismFisheye => {
            return Err(NerfstudioError::UnsupportedCamera { camera_id: cam.camera_id, model: cam.model.name() })
        }
    };
    for (k, v) in [("fl_x", fx), ("fl_y", fy), ("cx", cx), ("cy", cy)] {
        out.insert(k.into(), v.into());
    }
    for (k, v) in dist {
        out.insert(k.into(), v.into());
    }
    out.insert("camera_model".into(), model.into());
    Ok(out)
}

/// The `transforms.json` document of a model (see the module docs).
pub fn transforms_json(rec: &Reconstruction) -> Result<serde_json::Value, NerfstudioError> {
    let mut cams = serde_json::Map::new();
    for (id, cam) in &rec.cameras {
        cams.insert(id.to_string(), camera_params(cam)?.into());
    }
    let single = rec.cameras.len() == 1;
    let mut out =
        if single { camera_params(rec.cameras.values().next().expect("one camera"))? } else { serde_json::Map::new() };
    let mut frames = Vec::new();
    for id in rec.registered_image_ids() {
        let (Some(image), Some(t)) = (rec.images.get(&id), transform_matrix(rec, id)) else { continue };
        let rows: Vec<Vec<f64>> = (0..4).map(|r| (0..4).map(|c| t[(r, c)]).collect()).collect();
        let mut frame = serde_json::Map::new();
        frame.insert("file_path".into(), format!("images/{}", image.name).into());
        frame.insert("transform_matrix".into(), serde_json::to_value(rows).expect("finite matrix"));
        frame.insert("colmap_im_id".into(), id.into());
        if !single {
            let cam = rec.cameras.get(&image.camera_id).expect("consistent model");
            frame.extend(camera_params(cam)?);
        }
        frames.push(serde_json::Value::Object(frame));
    }
    if frames.is_empty() {
        return Err(NerfstudioError::Empty);
    }
    out.insert("frames".into(), frames.into());
    let a = applied_transform();
    let rows: Vec<Vec<f64>> = (0..3).map(|r| (0..4).map(|c| if c < 3 { a[(r, c)] } else { 0.0 }).collect()).collect();
    out.insert("applied_transform".into(), serde_json::to_value(rows).expect("finite matrix"));
    out.insert("ply_file_path".into(), "sparse_pc.ply".into());
    Ok(serde_json::Value::Object(out))
}

/// Writes `<dir>/transforms.json` and `<dir>/sparse_pc.ply` (each to a temporary file, then
/// renamed; nothing is written when the model cannot be exported), and, when `images` is
/// given, links `<dir>/images` to it (refused when `<dir>/images` exists and is something else).
pub fn write_nerfstudio(rec: &Reconstruction, dir: &Path, images: Option<&Path>) -> Result<(), NerfstudioError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |error| NerfstudioError::Io { path, error }
    };
    let doc = transforms_json(rec)?;
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    if let Some(images) = images {
        let link = dir.join("images");
        let target = std::fs::canonicalize(images).map_err(io(images))?;
        match std::fs::canonicalize(&link) {
            Ok(existing) if existing == target => {}
            Ok(_) => {
                return Err(NerfstudioError::Io {
                    error: std::io::Error::new(
                        std::io::ErrorKind::AlreadyExists,
                        format!("exists and is not {}; remove it or choose another output folder", target.display()),
                    ),
                    path: link,
                })
            }
            Err(_) => std::os::unix::fs::symlink(&target, &link).map_err(io(&link))?,
        }
    }
    let mut points = rec.clone();
    let a = applied_transform();
    for p in points.points3d.values_mut() {
        p.xyz = a * p.xyz;
    }
    write_points_ply(&points, &dir.join("sparse_pc.ply"))?;
    let path = dir.join("transforms.json");
    let tmp = dir.join(format!(".transforms.json.tmp-{}", std::process::id()));
    let text = serde_json::to_string_pretty(&doc).expect("json");
    std::fs::write(&tmp, text + "\n").map_err(io(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io(&path))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use gluemap_core::scene::{Image, Point3D, Rigid3};
    use nalgebra::{UnitQuaternion, Vector3};

    fn model(cameras: &[(u32, CameraModelId)]) -> Reconstruction {
        let mut rec = Reconstruction::new();
        for &(id, m) in cameras {
            let mut cam = Camera::new(id, m, 500.0, 640, 480);
            if m == CameraModelId::SimpleRadial {
                cam.params[3] = -0.05;
            }
            rec.cameras.insert(id, cam);
        }
        for (k, &(cam, _)) in cameras.iter().cycle().take(3).enumerate() {
            let image_id = k as u32 + 1;
            let pose = Rigid3 {
                rotation: UnitQuaternion::from_euler_angles(0.1 * k as f64, -0.3, 0.2 + k as f64),
                translation: Vector3::new(k as f64, -1.0, 2.0),
            };
            let image = Image { image_id, name: format!("im{k}.png"), camera_id: cam, frame_id: 0, points2d: vec![] };
            rec.add_image_with_trivial_frame(image, Some(pose));
        }
        rec.points3d
            .insert(1, Point3D { xyz: Vector3::new(0.5, -2.0, 7.0), color: [1, 2, 3], error: 0.0, track: vec![] });
        rec
    }

    #[test]
    fn poses_are_opengl_camera_to_world_in_the_reoriented_world() {
        let rec = model(&[(1, CameraModelId::SimpleRadial)]);
        let a = applied_transform();
        let x = Vector3::new(0.5, -2.0, 7.0);
        for id in rec.registered_image_ids() {
            let t = transform_matrix(&rec, id).unwrap();
            let cam_from_world = rec.cam_from_world(id).unwrap();
            // The point in nerfstudio's camera frame (OpenGL axes) is COLMAP's with y and z negated.
            let p_gl = t.try_inverse().unwrap() * (a * x).push(1.0);
            let p_cv = cam_from_world.rotation * x + cam_from_world.translation;
            assert!((p_gl.xyz() - Vector3::new(p_cv.x, -p_cv.y, -p_cv.z)).norm() < 1e-12, "image {id}");
            // The camera centre is the translation column, in the re-oriented world.
            assert!((t.fixed_view::<3, 1>(0, 3) - a * cam_from_world.center()).norm() < 1e-12);
            assert_eq!(t.row(3), nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0));
        }
        let doc = transforms_json(&rec).unwrap();
        assert_eq!(doc["camera_model"], "OPENCV");
        assert_eq!(
            (doc["fl_x"].as_f64(), doc["fl_y"].as_f64(), doc["k1"].as_f64()),
            (Some(500.0), Some(500.0), Some(-0.05))
        );
        assert_eq!(
            (doc["cx"].as_f64(), doc["cy"].as_f64(), doc["w"].as_u64(), doc["h"].as_u64()),
            (Some(320.0), Some(240.0), Some(640), Some(480))
        );
        assert_eq!(doc["frames"].as_array().unwrap().len(), 3);
        assert_eq!(doc["frames"][1]["file_path"], "images/im1.png");
        assert_eq!(doc["frames"][1]["colmap_im_id"], 2);
        assert!(doc["frames"][0].get("fl_x").is_none(), "one camera: intrinsics at the top level only");
        assert_eq!(
            doc["applied_transform"],
            serde_json::json!([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0]])
        );
    }

    #[test]
    fn several_cameras_go_per_frame_and_unsupported_models_are_refused() {
        let rec = model(&[(1, CameraModelId::Pinhole), (2, CameraModelId::OpenCvFisheye)]);
        let doc = transforms_json(&rec).unwrap();
        assert!(doc.get("fl_x").is_none());
        assert_eq!(doc["frames"][0]["camera_model"], "OPENCV");
        assert_eq!(doc["frames"][1]["camera_model"], "OPENCV_FISHEYE");
        assert_eq!(doc["frames"][1]["k4"].as_f64(), Some(0.0));

        let bad = model(&[(1, CameraModelId::FullOpenCv)]);
        let err = transforms_json(&bad).unwrap_err().to_string();
        assert!(err.contains("camera 1") && err.contains("FULL_OPENCV"), "{err}");
        let dir = tempfile::tempdir().unwrap();
        assert!(write_nerfstudio(&bad, &dir.path().join("ns"), None).is_err());
        assert!(!dir.path().join("ns").exists(), "nothing written for a refused model");
    }

    #[test]
    fn writes_the_files_and_links_the_images() {
        let rec = model(&[(1, CameraModelId::SimpleRadial)]);
        let dir = tempfile::tempdir().unwrap();
        let images = dir.path().join("imgs");
        std::fs::create_dir(&images).unwrap();
        let out = dir.path().join("ns");
        write_nerfstudio(&rec, &out, Some(&images)).unwrap();
        let doc: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("transforms.json")).unwrap()).unwrap();
        assert_eq!(doc, transforms_json(&rec).unwrap());
        let pts = crate::ply::read_points_ply(&out.join("sparse_pc.ply")).unwrap();
        let moved = applied_transform() * Vector3::new(0.5, -2.0, 7.0);
        assert_eq!(pts[0].xyz, [moved.x as f32, moved.y as f32, moved.z as f32]);
        assert_eq!(std::fs::canonicalize(out.join("images")).unwrap(), std::fs::canonicalize(&images).unwrap());
        // Again into the same folder: fine; with another image folder: refused.
        write_nerfstudio(&rec, &out, Some(&images)).unwrap();
        let other = dir.path().join("other");
        std::fs::create_dir(&other).unwrap();
        assert!(write_nerfstudio(&rec, &out, Some(&other)).is_err());
        let names: Vec<_> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 3, "no temporary left: {names:?}");
    }
}
