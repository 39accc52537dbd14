//! Known values: gluemap's camera-model projection against pycolmap 4.2.1, for every model,
//! both directions, to 1e-9 (absolute, pixels and normalized coordinates).
//!
//! `tests/python/camera_models_reference.py` builds a fixed realistic camera of each model
//! and records pycolmap's `img_from_cam` (with and without the cheirality check) for fixed
//! camera-frame points and `cam_from_img` for fixed pixels (a grid over the image, pixels far
//! outside it, and the projections of the points). Failures must agree too: where pycolmap
//! returns None we must return None / an error, and vice versa — with one documented
//! exception: for fisheye pixels whose ray is at 90° or more from the axis, COLMAP returns the
//! unscaled fisheye coordinates (norm θ ≥ π/2) while gluemap reports
//! `UndistortError::BeyondFisheyeHemisphere`.

use gluemap_core::scene::projection::UndistortError;
use gluemap_core::scene::{CameraModelId, ALL_CAMERA_MODELS};
use gluemap_tests::{python_script, require_pycolmap, run_python};
use nalgebra::{Vector2, Vector3};
use serde_json::Value;
use std::collections::BTreeSet;

const TOL: f64 = 1e-9;

fn vec_of(v: &Value) -> Option<Vec<f64>> {
    v.as_array().map(|a| a.iter().map(|x| x.as_f64().expect("number")).collect())
}

#[test]
fn camera_models_match_pycolmap() {
    let Some(py) = require_pycolmap("camera_models_match_pycolmap") else { return };
    let out = run_python(&py, &python_script("camera_models_reference.py"), &[]);
    let doc: Value = serde_json::from_str(&out).expect("reference script prints JSON");
    let cameras = doc["cameras"].as_array().expect("cameras");

    let mut models_seen = BTreeSet::new();
    let (mut n_proj, mut n_proj_none, mut n_unproj, mut n_unproj_none, mut n_beyond) = (0, 0, 0, 0, 0);
    let (mut max_px, mut max_n) = (0.0f64, 0.0f64);
    for cam in cameras {
        let name = cam["model"].as_str().expect("model name");
        let model: CameraModelId = name.parse().expect("supported model");
        models_seen.insert(model);
        let params = vec_of(&cam["params"]).expect("params");

        for e in cam["img_from_cam"].as_array().expect("img_from_cam") {
            let p = vec_of(&e["p"]).expect("p");
            let p = Vector3::new(p[0], p[1], p[2]);
            for (key, ours) in
                [("xy", model.img_from_cam(&params, &p)), ("xy_unchecked", model.img_from_cam_unchecked(&params, &p))]
            {
                match (vec_of(&e[key]), ours) {
                    (Some(want), Some(got)) => {
                        let err = (got - Vector2::new(want[0], want[1])).norm();
                        assert!(
                            err < TOL,
                            "{name} {params:?} {key}({p:?}): ours {got:?}, pycolmap {want:?} (|Δ| = {err:e})"
                        );
                        max_px = max_px.max(err);
                        n_proj += 1;
                    }
                    (None, None) => n_proj_none += 1,
                    (want, got) => panic!("{name} {params:?} {key}({p:?}): ours {got:?}, pycolmap {want:?}"),
                }
            }
            // The Jacobian variants give the same pixels and fail in the same places.
            assert_eq!(model.img_from_cam_with_jacobians(&params, &p).map(|r| r.0), model.img_from_cam(&params, &p));
            assert_eq!(
                model.img_from_cam_unchecked_with_jacobians(&params, &p).map(|r| r.0),
                model.img_from_cam_unchecked(&params, &p)
            );
        }

        for e in cam["cam_from_img"].as_array().expect("cam_from_img") {
            let xy = vec_of(&e["xy"]).expect("xy");
            let xy = Vector2::new(xy[0], xy[1]);
            match (vec_of(&e["n"]), model.cam_from_img(&params, &xy)) {
                (Some(want), Ok(got)) => {
                    let err = (got - Vector2::new(want[0], want[1])).norm();
                    assert!(
                        err < TOL,
                        "{name} {params:?} cam_from_img({xy:?}): ours {got:?}, pycolmap {want:?} (|Δ| = {err:e})"
                    );
                    max_n = max_n.max(err);
                    n_unproj += 1;
                }
                (None, Err(UndistortError::NotConverged { .. })) => n_unproj_none += 1,
                (Some(want), Err(UndistortError::BeyondFisheyeHemisphere { theta, .. })) => {
                    // COLMAP skipped the tan θ/θ scaling: its value is the fisheye point itself.
                    assert!(model.is_fisheye(), "{name}");
                    let norm = Vector2::new(want[0], want[1]).norm();
                    assert!(
                        theta >= 1.5 && (norm - theta).abs() < 1e-9,
                        "{name} {xy:?}: θ = {theta}, pycolmap {want:?}"
                    );
                    n_beyond += 1;
                }
                (want, got) => panic!("{name} {params:?} cam_from_img({xy:?}): ours {got:?}, pycolmap {want:?}"),
            }
        }
    }
    eprintln!(
        "pycolmap {}: {n_proj} projections (max |Δ| {max_px:.1e} px), {n_proj_none} agreed rejections; \
         {n_unproj} unprojections (max |Δ| {max_n:.1e}), {n_unproj_none} agreed non-convergences, \
         {n_beyond} fisheye pixels beyond 90°",
        doc["pycolmap_version"]
    );
    assert_eq!(models_seen.len(), ALL_CAMERA_MODELS.len(), "every model is covered: {models_seen:?}");
    // The comparison really exercised every branch.
    assert!(n_proj > 500 && n_unproj > 1000, "{n_proj} projections, {n_unproj} unprojections");
    assert!(n_proj_none > 100, "cheirality / camera-plane rejections: {n_proj_none}");
    assert!(n_unproj_none >= 10, "non-converging undistortions: {n_unproj_none}");
    assert!(n_beyond >= 3, "fisheye pixels beyond the hemisphere: {n_beyond}");
}
