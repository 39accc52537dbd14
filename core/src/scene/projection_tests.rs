//! Unit tests of [`super`] (the camera-model projection): round trips, analytic Jacobians
//! against finite differences, cheirality handling and failure reporting, for every model.
//! Known values against pycolmap live in `tests/tests/camera_models_pycolmap.rs`.

use super::*;
use crate::scene::camera_model::ALL_CAMERA_MODELS;
use nalgebra::{UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A random camera of `model` with realistic parameters: image 640–4000 px wide, focal
/// length 0.6–1.5 × the larger side (fisheye: 0.25–0.45 ×), principal point within 3 % of
/// the centre, and distortion magnitudes of real calibrated lenses.
fn random_camera(model: CameraModelId, rng: &mut ChaCha8Rng) -> (Vec<f64>, f64, f64) {
    let w = rng.random_range(640..=4000) as f64;
    let h = (w * rng.random_range(0.5..1.0)).round();
    let max_dim = w.max(h);
    let f =
        if model.is_fisheye() { max_dim * rng.random_range(0.25..0.45) } else { max_dim * rng.random_range(0.6..1.5) };
    let fy = f * rng.random_range(0.98..1.02);
    let cx = 0.5 * w * (1.0 + rng.random_range(-0.03..0.03));
    let cy = 0.5 * h * (1.0 + rng.random_range(-0.03..0.03));
    let mut u = |m: f64| rng.random_range(-m..m);
    let params = match model {
        CameraModelId::SimplePinhole => vec![f, cx, cy],
        CameraModelId::Pinhole => vec![f, fy, cx, cy],
        CameraModelId::SimpleRadial => vec![f, cx, cy, u(0.15)],
        CameraModelId::Radial => vec![f, cx, cy, u(0.15), u(0.05)],
        CameraModelId::OpenCv => vec![f, fy, cx, cy, u(0.25), u(0.08), u(2e-3), u(2e-3)],
        CameraModelId::OpenCvFisheye => vec![f, fy, cx, cy, u(0.05), u(0.02), u(5e-3), u(1e-3)],
        CameraModelId::FullOpenCv => {
            vec![f, fy, cx, cy, u(0.3), u(0.1), u(2e-3), u(2e-3), u(0.02), u(0.1), u(0.03), u(0.01)]
        }
        CameraModelId::SimpleRadialFisheye => vec![f, cx, cy, u(0.05)],
        CameraModelId::RadialFisheye => vec![f, cx, cy, u(0.05), u(0.01)],
        CameraModelId::ThinPrismFisheye => {
            vec![f, fy, cx, cy, u(0.05), u(0.02), u(1e-3), u(1e-3), u(5e-3), u(1e-3), u(1e-3), u(1e-3)]
        }
    };
    assert_eq!(params.len(), model.num_params());
    (params, w, h)
}

/// Whether the distortion is comfortably invertible along the segment from the principal
/// axis to the (fisheye / normalized) point `(uu, vv)`: `det(I + ∂D/∂x) > 0.25` everywhere
/// on it. Random lens parameters can fold the image near its corners; such points have no
/// unique inverse (COLMAP included), so they are excluded from the round-trip samples.
fn well_behaved(model: CameraModelId, params: &[f64], uu: f64, vv: f64) -> bool {
    let k = Intrinsics::split(model, params).unwrap();
    (1..=40).all(|i| {
        let t = i as f64 / 40.0;
        let mut j = Matrix2::zeros();
        distortion(model, k.extra, t * uu, t * vv, Some(&mut j), None);
        (Matrix2::identity() + j).determinant() > 0.25
    })
}

/// A random camera-frame point (depth 0.5–20) that projects inside the `w × h` image
/// through a well-behaved part of the lens; fisheye rays up to 83° off the axis.
fn random_point_in_fov(
    model: CameraModelId,
    params: &[f64],
    w: f64,
    h: f64,
    rng: &mut ChaCha8Rng,
) -> Option<Vector3<f64>> {
    let k = Intrinsics::split(model, params).unwrap();
    for _ in 0..1000 {
        let px = rng.random_range(0.0..w);
        let py = rng.random_range(0.0..h);
        let s = rng.random_range(0.7..1.3);
        let (mut a, mut b) = ((px - k.cx) / k.fx * s, (py - k.cy) / k.fy * s);
        let (uu, vv) = (a, b);
        if model.is_fisheye() {
            let theta = (a * a + b * b).sqrt();
            if theta > 1.45 {
                continue;
            }
            let scale = if theta > 0.0 { theta.tan() / theta } else { 1.0 };
            a *= scale;
            b *= scale;
        }
        if !well_behaved(model, params, uu, vv) {
            continue;
        }
        let z = rng.random_range(0.5..20.0);
        let p = Vector3::new(a * z, b * z, z);
        match model.img_from_cam(params, &p) {
            Some(xy) if (0.0..=w).contains(&xy[0]) && (0.0..=h).contains(&xy[1]) => return Some(p),
            _ => continue,
        }
    }
    None
}

#[test]
fn round_trip_recovers_normalized_coordinates_for_every_model() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x636f_6c6d_6170);
    for model in ALL_CAMERA_MODELS {
        let (mut max_err, mut max_err_wide, mut max_ang_wide) = (0.0f64, 0.0f64, 0.0f64);
        let mut n = 0;
        for _ in 0..20 {
            let (params, w, h) = random_camera(model, &mut rng);
            for _ in 0..200 {
                let Some(p) = random_point_in_fov(model, &params, w, h, &mut rng) else { continue };
                let xy = model.img_from_cam(&params, &p).expect("point in front of the camera projects");
                let got = model
                    .cam_from_img(&params, &xy)
                    .unwrap_or_else(|e| panic!("{model} params {params:?} pixel {xy:?}: {e}"));
                let want = Vector2::new(p[0] / p[2], p[1] / p[2]);
                let err = (got - want).norm();
                // Normalized coordinates grow like tan θ, so far off the axis of a fisheye
                // (θ up to 83° here) a fixed angular accuracy means a larger error in them:
                // ∂ tan θ/∂θ = 1 + tan² θ. COLMAP's stopping rule (step < 1e-5, then one
                // quadratically convergent step) leaves ~1e-11 in θ, i.e. ~1e-9 in tan θ at
                // 80°. The bound is therefore absolute (1e-9) for every perspective model
                // and for fisheye rays up to 60°, and 1e-9 on err / (1 + ‖n‖²) — the ray's
                // angular error in radians — for wider fisheye rays.
                let wide = model.is_fisheye() && want.norm() > 60f64.to_radians().tan();
                let bound_err = if wide { err / (1.0 + want.norm_squared()) } else { err };
                assert!(
                    bound_err < 1e-9,
                    "{model} params {params:?} point {p:?}: round-trip error {err:e} (got {got:?}, want {want:?})"
                );
                if wide {
                    max_err_wide = max_err_wide.max(err);
                    max_ang_wide = max_ang_wide.max(bound_err);
                } else {
                    max_err = max_err.max(err);
                }
                n += 1;
            }
        }
        assert!(n >= 3000, "{model}: only {n} usable samples");
        eprintln!(
            "{model:>22}: {n} round trips, max normalized error {max_err:.2e} (fisheye beyond 60°: {max_err_wide:.2e}, \
             angular {max_ang_wide:.2e} rad)"
        );
    }
}

/// Central differences with one Richardson step (error O(h⁴)).
fn richardson<F: Fn(f64) -> Vector2<f64>>(f: F, h: f64) -> Vector2<f64> {
    let d = |h: f64| (f(h) - f(-h)) / (2.0 * h);
    (d(h / 2.0) * 4.0 - d(h)) / 3.0
}

/// Compares analytic Jacobians with finite differences column by column:
/// `‖fd − analytic‖ ≤ 1e-6 · max(‖analytic‖, 1e-3)` (relative, with an absolute floor for
/// columns that are almost zero, where finite differences cannot resolve relative errors).
fn check_jacobians(model: CameraModelId, params: &[f64], p: &Vector3<f64>, unchecked: bool) -> f64 {
    let project = |params: &[f64], p: &Vector3<f64>| {
        if unchecked {
            model.img_from_cam_unchecked(params, p)
        } else {
            model.img_from_cam(params, p)
        }
    };
    let (xy, j_point, j_params) = if unchecked {
        model.img_from_cam_unchecked_with_jacobians(params, p)
    } else {
        model.img_from_cam_with_jacobians(params, p)
    }
    .expect("projects");
    assert_eq!(xy, project(params, p).unwrap(), "{model}: the Jacobian variant must give the same pixel");
    let mut worst = 0.0f64;
    let mut check = |what: String, fd: Vector2<f64>, an: Vector2<f64>| {
        let err = (fd - an).norm() / an.norm().max(1e-3);
        assert!(err < 1e-6, "{model} {what} at p = {p:?}, params {params:?}: analytic {an:?} vs finite differences {fd:?} (rel. error {err:e})");
        worst = worst.max(err);
    };
    let hp = 1e-3 * p.norm().max(1.0);
    for i in 0..3 {
        let fd = richardson(
            |h| {
                let mut q = *p;
                q[i] += h;
                project(params, &q).unwrap()
            },
            hp,
        );
        check(format!("d/dp[{i}]"), fd, j_point.column(i).into_owned());
    }
    for j in 0..model.num_params() {
        // Pixels are at most linear in f, cx, cy and (except FULL_OPENCV's k4..k6) in the
        // distortion coefficients, so a large step costs no truncation error and keeps the
        // rounding error (ε |x| / h) small.
        let hj = 1e-2 * params[j].abs().max(1.0);
        let fd = richardson(
            |h| {
                let mut q = params.to_vec();
                q[j] += h;
                project(&q, p).unwrap()
            },
            hj,
        );
        check(format!("d/d{}", model.param_names()[j]), fd, j_params.column(j).into_owned());
    }
    for j in model.num_params()..MAX_NUM_PARAMS {
        assert_eq!(j_params.column(j).norm(), 0.0, "{model}: unused parameter column {j} must be zero");
    }
    worst
}

#[test]
fn jacobians_match_finite_differences_for_every_model() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x6a61_636f_6269);
    for model in ALL_CAMERA_MODELS {
        let mut worst = 0.0f64;
        let mut n = 0;
        for _ in 0..10 {
            let (params, w, h) = random_camera(model, &mut rng);
            for _ in 0..40 {
                let Some(p) = random_point_in_fov(model, &params, w, h, &mut rng) else { continue };
                worst = worst.max(check_jacobians(model, &params, &p, false));
                // The same point mirrored behind the camera, through the unchecked projection.
                let q = -p * rng.random_range(0.5..2.0);
                worst = worst.max(check_jacobians(model, &params, &q, true));
                n += 1;
            }
        }
        // Points on and very close to the optical axis (fisheye series branch, r → 0).
        let (params, _, _) = random_camera(model, &mut rng);
        for p in [Vector3::new(1e-5, -2e-5, 2.0), Vector3::new(3e-4, 2e-4, 1.0), Vector3::new(0.0, 0.0, 3.0)] {
            worst = worst.max(check_jacobians(model, &params, &p, false));
        }
        assert!(n >= 300, "{model}: only {n} usable samples");
        eprintln!("{model:>22}: {n} points (×2), worst Jacobian relative error {worst:.2e}");
    }
}

#[test]
fn jacobian_chain_rule_through_a_pose_matches_finite_differences() {
    // d pixel / d x_world = (d pixel / d p_cam) · R — a sanity check of the layout for BA.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (params, w, h) = random_camera(CameraModelId::OpenCv, &mut rng);
    let cam = Camera {
        camera_id: 1,
        model: CameraModelId::OpenCv,
        width: w as u64,
        height: h as u64,
        params,
        has_prior_focal_length: false,
    };
    let pose = Rigid3::new(UnitQuaternion::from_euler_angles(0.1, -0.3, 0.2), Vector3::new(0.2, -0.1, 0.5));
    let p = random_point_in_fov(cam.model, &cam.params, w, h, &mut rng).unwrap();
    let x_world = pose.inverse().transform_point(&p);
    let (xy, j_point, _) = cam.img_from_cam_with_jacobians(&p).unwrap();
    assert!((cam.img_from_world(&pose, &x_world).unwrap() - xy).norm() < 1e-9);
    let j_world = j_point * pose.rotation_matrix();
    for i in 0..3 {
        let fd = richardson(
            |h| {
                let mut x = x_world;
                x[i] += h;
                cam.img_from_world(&pose, &x).unwrap()
            },
            1e-4,
        );
        let an = j_world.column(i).into_owned();
        assert!((fd - an).norm() < 1e-6 * an.norm(), "column {i}: {fd:?} vs {an:?}");
    }
}

#[test]
fn known_values_pinhole_and_fisheye() {
    // SIMPLE_PINHOLE: x = f u / w + cx.
    let p = Vector3::new(0.2, -0.1, 2.0);
    let xy = CameraModelId::SimplePinhole.img_from_cam(&[100.0, 50.0, 40.0], &p).unwrap();
    assert_eq!(xy, Vector2::new(100.0 * 0.1 + 50.0, 100.0 * -0.05 + 40.0));
    // PINHOLE round trip is exact up to rounding.
    let n = CameraModelId::Pinhole.cam_from_img(&[100.0, 120.0, 50.0, 40.0], &Vector2::new(60.0, 28.0)).unwrap();
    assert!((n - Vector2::new(0.1, -0.1)).norm() < 1e-15);
    // SIMPLE_RADIAL: x = f u (1 + k r²) + cx.
    let xy = CameraModelId::SimpleRadial.img_from_cam(&[100.0, 50.0, 40.0, 0.1], &Vector3::new(0.3, 0.4, 1.0)).unwrap();
    assert!((xy - Vector2::new(100.0 * 0.3 * 1.025 + 50.0, 100.0 * 0.4 * 1.025 + 40.0)).norm() < 1e-12);
    // Equidistant fisheye without distortion: the pixel radius is f θ.
    let theta = 1.2f64;
    let p = Vector3::new(theta.sin(), 0.0, theta.cos());
    let xy = CameraModelId::SimpleRadialFisheye.img_from_cam(&[300.0, 500.0, 400.0, 0.0], &p).unwrap();
    assert!((xy - Vector2::new(500.0 + 300.0 * theta, 400.0)).norm() < 1e-9);
    // The optical axis maps to the principal point for every model.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for model in ALL_CAMERA_MODELS {
        let (params, _, _) = random_camera(model, &mut rng);
        let xy = model.img_from_cam(&params, &Vector3::new(0.0, 0.0, 5.0)).unwrap();
        let [cxi, cyi] = model.principal_point_idxs();
        let pp = Vector2::new(params[cxi], params[cyi]);
        assert!((xy - pp).norm() < 1e-12, "{model}: {xy:?} vs {pp:?}");
        let n = model.cam_from_img(&params, &pp).unwrap();
        assert!(n.norm() < 1e-15, "{model}: principal point unprojects to {n:?}");
    }
}

#[test]
fn cheirality_checked_and_unchecked() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for model in ALL_CAMERA_MODELS {
        let (params, w, h) = random_camera(model, &mut rng);
        for _ in 0..50 {
            let p = random_point_in_fov(model, &params, w, h, &mut rng).unwrap();
            let front = model.img_from_cam(&params, &p).unwrap();
            assert_eq!(model.img_from_cam_unchecked(&params, &p), Some(front), "{model}: same result in front");
            // Behind the camera: rejected with the cheirality check, mirrored without it.
            let behind = -p;
            assert_eq!(model.img_from_cam(&params, &behind), None, "{model}");
            assert_eq!(model.img_from_cam_with_jacobians(&params, &behind), None, "{model}");
            let mirrored = model.img_from_cam_unchecked(&params, &behind).unwrap();
            // (−u)/(−w) == u/w exactly in IEEE arithmetic, so the mirror image is bit-identical.
            assert_eq!(mirrored, front, "{model}");
        }
        // On the camera plane (|w| < ε) neither variant projects; just above ε both do.
        for w in [0.0, -0.0, 1e-17, -1e-17] {
            let p = Vector3::new(0.3, 0.2, w);
            assert_eq!(model.img_from_cam(&params, &p), None, "{model} w={w}");
            assert_eq!(model.img_from_cam_unchecked(&params, &p), None, "{model} w={w}");
        }
        let tiny = Vector3::new(1e-20, 0.0, 1e-15);
        assert!(model.img_from_cam(&params, &tiny).is_some(), "{model}");
        assert!(model.img_from_cam_unchecked(&params, &-tiny).is_some(), "{model}");
        assert!(model.img_from_cam(&params, &-tiny).is_none(), "{model}");
    }
}

#[test]
fn fisheye_projects_rays_at_wide_angles_and_unprojects_them() {
    // A fisheye sees rays close to 90°: COLMAP's atan keeps them finite.
    let params = [400.0, 410.0, 960.0, 540.0, 0.01, -0.002, 1e-4, 0.0];
    let model = CameraModelId::OpenCvFisheye;
    for deg in [0.0f64, 10.0, 45.0, 80.0, 89.0] {
        let t = deg.to_radians();
        let p = Vector3::new(t.sin() * 0.6, t.sin() * 0.8, t.cos());
        let xy = model.img_from_cam(&params, &p).unwrap();
        let n = model.cam_from_img(&params, &xy).unwrap();
        let want = Vector2::new(p[0] / p[2], p[1] / p[2]);
        assert!((n - want).norm() <= 1e-9 * want.norm().max(1.0), "{deg}°: {n:?} vs {want:?}");
    }
}

#[test]
fn failures_are_reported_not_nan() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for model in ALL_CAMERA_MODELS {
        let (params, _, _) = random_camera(model, &mut rng);
        // Non-finite pixels.
        for xy in
            [Vector2::new(f64::NAN, 10.0), Vector2::new(10.0, f64::INFINITY), Vector2::new(f64::NEG_INFINITY, f64::NAN)]
        {
            let e = model.cam_from_img(&params, &xy).unwrap_err();
            assert!(matches!(e, UndistortError::NonFiniteInput { .. }), "{model}: {e}");
            assert!(model.cam_ray_from_img(&params, &xy).is_err());
        }
        // Wildly out-of-range pixels: an error for every distorted model, a finite (exact)
        // value for the pinhole models.
        for xy in [Vector2::new(1e12, -1e12), Vector2::new(1e300, 1e300), Vector2::new(-3e200, 0.5)] {
            match model.cam_from_img(&params, &xy) {
                Ok(n) => {
                    assert!(
                        matches!(model, CameraModelId::SimplePinhole | CameraModelId::Pinhole),
                        "{model}: {xy:?} gave {n:?}"
                    );
                    assert!(n[0].is_finite() && n[1].is_finite());
                }
                Err(e) => {
                    assert!(!matches!(model, CameraModelId::SimplePinhole | CameraModelId::Pinhole), "{model}: {e}");
                    assert!(
                        matches!(
                            e,
                            UndistortError::NotConverged { .. } | UndistortError::BeyondFisheyeHemisphere { .. }
                        ),
                        "{model}: {e}"
                    );
                    // The message names the model and the pixel.
                    let msg = e.to_string();
                    assert!(msg.contains(model.name()), "{msg}");
                }
            }
        }
        // Wrong parameter count.
        let short = &params[..params.len() - 1];
        let e = model.cam_from_img(short, &Vector2::new(1.0, 2.0)).unwrap_err();
        assert!(
            matches!(e, UndistortError::WrongParamCount { got, expected, .. } if got + 1 == expected),
            "{model}: {e}"
        );
        assert_eq!(model.img_from_cam(short, &Vector3::new(0.0, 0.0, 1.0)), None);
        // Non-finite or overflowing points do not project.
        for p in
            [Vector3::new(f64::NAN, 0.0, 1.0), Vector3::new(0.0, 0.0, f64::NAN), Vector3::new(1e308, 1e308, 1e-300)]
        {
            assert_eq!(model.img_from_cam(&params, &p), None, "{model}: {p:?}");
            assert_eq!(model.img_from_cam_unchecked(&params, &p), None, "{model}: {p:?}");
            assert!(model.img_from_cam_with_jacobians(&params, &p).is_none(), "{model}: {p:?}");
        }
        // Degenerate parameters (zero focal length) give an error, not inf.
        let mut zero_f = params.clone();
        for &i in model.focal_length_idxs() {
            zero_f[i] = 0.0;
        }
        let [cxi, cyi] = model.principal_point_idxs();
        let e = model.cam_from_img(&zero_f, &Vector2::new(params[cxi] + 10.0, params[cyi] + 10.0)).unwrap_err();
        assert!(matches!(e, UndistortError::NonFiniteResult { .. }), "{model}: {e}");
    }
}

#[test]
fn strong_barrel_distortion_beyond_the_fold_does_not_converge() {
    // x(1 + k x²) with k = −0.5 peaks at x = √(2/3) (distorted radius 0.544): pixels beyond
    // that have no preimage, and COLMAP's Newton iteration gives up (pycolmap returns None).
    let params = [800.0, 500.0, 400.0, -0.5];
    let model = CameraModelId::SimpleRadial;
    let ok = model.cam_from_img(&params, &Vector2::new(900.0, 400.0)).unwrap();
    assert!((ok - Vector2::new(0.618_033_988_749_895, 0.0)).norm() < 1e-9, "{ok:?}");
    for x in [1500.0, 3000.0] {
        let e = model.cam_from_img(&params, &Vector2::new(x, 400.0)).unwrap_err();
        assert!(matches!(e, UndistortError::NotConverged { iterations: 100, .. }), "{e}");
    }
}

#[test]
fn fisheye_beyond_the_hemisphere_is_an_error() {
    // Undistorted angle θ = (1500 − 500)/300 = 3.33 rad > 90°: COLMAP would return (3.33, 0)
    // unscaled; we refuse.
    let model = CameraModelId::SimpleRadialFisheye;
    let params = [300.0, 500.0, 400.0, 0.0];
    let e = model.cam_from_img(&params, &Vector2::new(1500.0, 400.0)).unwrap_err();
    match e {
        UndistortError::BeyondFisheyeHemisphere { theta, .. } => assert!((theta - 10.0 / 3.0).abs() < 1e-12, "{theta}"),
        other => panic!("{other}"),
    }
    // Exactly 90°: θ cos θ ≈ 1e-16 ≤ ε.
    let x = 500.0 + 300.0 * std::f64::consts::FRAC_PI_2;
    assert!(matches!(
        model.cam_from_img(&params, &Vector2::new(x, 400.0)),
        Err(UndistortError::BeyondFisheyeHemisphere { .. })
    ));
    // Just inside: a large but finite normalized coordinate tan θ.
    let x = 500.0 + 300.0 * 1.5;
    let n = model.cam_from_img(&params, &Vector2::new(x, 400.0)).unwrap();
    assert!((n[0] - 1.5f64.tan()).abs() < 1e-9 * 1.5f64.tan(), "{n:?}");
}

#[test]
fn camera_wrappers_forward_to_the_model() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    for model in ALL_CAMERA_MODELS {
        let (params, w, h) = random_camera(model, &mut rng);
        let cam = Camera {
            camera_id: 3,
            model,
            width: w as u64,
            height: h as u64,
            params: params.clone(),
            has_prior_focal_length: false,
        };
        let p = random_point_in_fov(model, &params, w, h, &mut rng).unwrap();
        let xy = cam.img_from_cam(&p).unwrap();
        assert_eq!(Some(xy), model.img_from_cam(&params, &p));
        assert_eq!(cam.img_from_cam_unchecked(&-p), model.img_from_cam_unchecked(&params, &-p));
        assert_eq!(cam.img_from_cam_with_jacobians(&p).unwrap().0, xy);
        assert_eq!(cam.cam_from_img(&xy), model.cam_from_img(&params, &xy));
        let ray = cam.cam_ray_from_img(&xy).unwrap();
        assert!((ray.norm() - 1.0).abs() < 1e-15 && ray[2] > 0.0);
        assert!((ray - p.normalize()).norm() < 1e-9, "{model}: {ray:?} vs {:?}", p.normalize());
        // img_from_world = img_from_cam(cam_from_world · x).
        let pose = Rigid3::new(UnitQuaternion::from_euler_angles(0.2, 0.1, -0.4), Vector3::new(1.0, 2.0, -0.5));
        let x_world = pose.inverse().transform_point(&p);
        let via_world = cam.img_from_world(&pose, &x_world).unwrap();
        assert!((via_world - xy).norm() < 1e-8, "{model}: {via_world:?} vs {xy:?}");
        assert_eq!(cam.img_from_world(&pose, &pose.inverse().transform_point(&-p)), None);
    }
}

#[test]
fn fisheye_scale_derivative_series_matches_closed_form() {
    // Both branches of g(r) = s'(r)/r agree around the switch at r = 1e-3, and the series
    // is the exact limit −2/3 at r → 0.
    let g = |r: f64| fisheye_scale_derivative_over_r(r, r.atan() / r);
    let closed = |r: f64| (1.0 / (1.0 + r * r) - r.atan() / r) / (r * r);
    for r in [1.5e-3, 3e-3, 1e-2] {
        assert!((g(r) - closed(r)).abs() < 1e-9, "r = {r}");
        let series = -2.0 / 3.0 + r * r * (4.0 / 5.0 - r * r * (6.0 / 7.0));
        assert!((series - closed(r)).abs() < 1e-9 + r.powi(6), "r = {r}");
    }
    assert!((g(1e-9) + 2.0 / 3.0).abs() < 1e-15);
    // Continuity across the switch (g' = 8r/5 ≈ 1.6e-3 there).
    assert!((g(0.999e-3) - g(1.001e-3)).abs() < 1e-8);
}
