//! Timing of gluemap's geometry solvers and two-view RANSAC (numbers in core/src/geometry/README.md).
//!
//! `cargo run -p gluemap-core --profile bench-fast --example geometry_timing [-- --dump DIR]`
//! With `--dump DIR` the synthetic two-view problems are written as CSV (x1 y1 x2 y2 per line) with
//! our configuration and inlier count, for the pycolmap cross-check in
//! `core/src/geometry/pycolmap_crosscheck.py`.

use std::time::Instant;

use gluemap_core::geometry::absolute_pose::PnpDlt;
use gluemap_core::geometry::essential::EssentialFivePoint;
use gluemap_core::geometry::fundamental::{FundamentalEightPoint, FundamentalSevenPoint};
use gluemap_core::geometry::homography::HomographyDlt;
use gluemap_core::geometry::p3p::P3P;
use gluemap_core::geometry::two_view::{estimate_two_view_geometry, TwoViewGeometryOptions};
use gluemap_core::scene::{Camera, CameraModelId, Rigid3};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Problem {
    p1: Vec<Vector2<f64>>,
    p2: Vec<Vector2<f64>>,
}

fn problem(seed: u64, n: usize, outlier_ratio: f64, planar: bool, cam: &Camera) -> Problem {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
    let rot = Rotation3::new(axis.normalize() * 0.15);
    let pose = Rigid3::new(
        UnitQuaternion::from_rotation_matrix(&rot),
        Vector3::new(-1.0, rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2)),
    );
    let (w, h) = (cam.width as f64, cam.height as f64);
    let (mut p1, mut p2) = (Vec::new(), Vec::new());
    while p1.len() < n {
        if (p1.len() as f64) < outlier_ratio * n as f64 {
            p1.push(Vector2::new(rng.random_range(0.0..w), rng.random_range(0.0..h)));
            p2.push(Vector2::new(rng.random_range(0.0..w), rng.random_range(0.0..h)));
            continue;
        }
        let z = if planar { 8.0 } else { rng.random_range(4.0..12.0) };
        let x = Vector3::new(rng.random_range(-0.5..0.5) * z, rng.random_range(-0.4..0.4) * z, z);
        let (Some(a), Some(b)) = (cam.img_from_cam(&x), cam.img_from_cam(&pose.transform_point(&x))) else { continue };
        if !(0.0..w).contains(&b[0]) || !(0.0..h).contains(&b[1]) {
            continue;
        }
        p1.push(a + Vector2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5)));
        p2.push(b + Vector2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5)));
    }
    Problem { p1, p2 }
}

fn time_solver<F: FnMut(usize) -> usize>(name: &str, calls: usize, mut f: F) {
    let t = Instant::now();
    let mut models = 0;
    for i in 0..calls {
        models += f(i);
    }
    let us = t.elapsed().as_secs_f64() * 1e6 / calls as f64;
    println!("{name:<28} {us:8.2} µs/call  ({:.2} models/call)", models as f64 / calls as f64);
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dump = args.iter().position(|a| a == "--dump").and_then(|i| args.get(i + 1)).cloned();
    let mut cam = Camera::new(1, CameraModelId::SimpleRadial, 1000.0, 1600, 1200);
    cam.params[3] = 0.01;

    // Solver timings on noise-free samples drawn from a 2000-point problem.
    let pr = problem(1, 2000, 0.0, false, &cam);
    let n1: Vec<Vector2<f64>> = pr.p1.iter().map(|p| cam.cam_from_img(p).unwrap()).collect();
    let n2: Vec<Vector2<f64>> = pr.p2.iter().map(|p| cam.cam_from_img(p).unwrap()).collect();
    let mut out: Vec<Matrix3<f64>> = Vec::new();
    let calls = 20000;
    time_solver("essential 5-point", calls, |i| {
        out.clear();
        let s = (i * 5) % 1990;
        EssentialFivePoint::solve(&n1[s..s + 5], &n2[s..s + 5], &mut out);
        out.len()
    });
    time_solver("essential 5-point (N=100)", 2000, |i| {
        out.clear();
        let s = (i * 5) % 1900;
        EssentialFivePoint::solve(&n1[s..s + 100], &n2[s..s + 100], &mut out);
        out.len()
    });
    time_solver("fundamental 7-point", calls, |i| {
        out.clear();
        let s = (i * 7) % 1990;
        FundamentalSevenPoint::solve(&pr.p1[s..s + 7], &pr.p2[s..s + 7], &mut out);
        out.len()
    });
    time_solver("fundamental 8-point (N=8)", calls, |i| {
        out.clear();
        let s = (i * 8) % 1990;
        FundamentalEightPoint::solve(&pr.p1[s..s + 8], &pr.p2[s..s + 8], &mut out);
        out.len()
    });
    time_solver("homography 4-point", calls, |i| {
        out.clear();
        let s = (i * 4) % 1990;
        HomographyDlt::solve(&pr.p1[s..s + 4], &pr.p2[s..s + 4], &mut out);
        out.len()
    });
    // P3P / PnP on random world points.
    let world: Vec<Vector3<f64>> = (0..2000)
        .map(|i| {
            let z = 4.0 + (i % 7) as f64;
            let a = cam.cam_from_img(&pr.p1[i]).unwrap();
            Vector3::new(a[0] * z, a[1] * z, z)
        })
        .collect();
    let mut poses: Vec<Rigid3> = Vec::new();
    time_solver("p3p", calls, |i| {
        poses.clear();
        let s = (i * 3) % 1990;
        P3P::solve(&n1[s..s + 3], &world[s..s + 3], &mut poses);
        poses.len()
    });
    time_solver("pnp dlt+gn (N=50)", 2000, |i| {
        poses.clear();
        let s = (i * 3) % 1900;
        PnpDlt::solve(&n1[s..s + 50], &world[s..s + 50], &mut poses);
        poses.len()
    });

    // Two-view geometry, 2000 matches, 50 % outliers.
    let matches: Vec<[u32; 2]> = (0..2000).map(|k| [k, k]).collect();
    for (label, prior) in [("uncalibrated (F + H)", false), ("calibrated (E + F + H)", true)] {
        let mut c = cam.clone();
        c.has_prior_focal_length = prior;
        for refine in [true, false] {
            let opts = TwoViewGeometryOptions { use_sampson_refinement: refine, ..Default::default() };
            let reps = 5;
            let mut total = 0.0;
            let mut last = None;
            for seed in 0..reps {
                let p = problem(100 + seed, 2000, 0.5, false, &c);
                let t = Instant::now();
                let g = estimate_two_view_geometry(&c, &p.p1, &c, &p.p2, &matches, &opts);
                total += t.elapsed().as_secs_f64();
                last = Some(g);
            }
            let g = last.unwrap();
            println!(
                "two-view {label:<24} sampson_refine={refine:<5} {:7.2} ms/pair  (last: {} with {} inliers)",
                total * 1e3 / reps as f64,
                g.config,
                g.inlier_matches.len()
            );
        }
    }

    if let Some(dir) = dump {
        std::fs::create_dir_all(&dir).expect("create dump dir");
        let cases =
            [("general_cal", false, true, 0.5), ("general_uncal", false, false, 0.5), ("planar_cal", true, true, 0.3)];
        for (seed, (name, planar, prior, outl)) in cases.iter().enumerate() {
            let mut c = cam.clone();
            c.has_prior_focal_length = *prior;
            let p = problem(200 + seed as u64, 1000, *outl, *planar, &c);
            let m: Vec<[u32; 2]> = (0..p.p1.len() as u32).map(|k| [k, k]).collect();
            let t = Instant::now();
            let reps = 5;
            let mut g = estimate_two_view_geometry(&c, &p.p1, &c, &p.p2, &m, &TwoViewGeometryOptions::default());
            for _ in 1..reps {
                g = estimate_two_view_geometry(&c, &p.p1, &c, &p.p2, &m, &TwoViewGeometryOptions::default());
            }
            let ms = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
            let mut s = format!("# prior={} config={} inliers={}\n", prior, g.config, g.inlier_matches.len());
            for (a, b) in p.p1.iter().zip(&p.p2) {
                s += &format!("{} {} {} {}\n", a[0], a[1], b[0], b[1]);
            }
            std::fs::write(format!("{dir}/{name}.txt"), s).expect("write dump");
            println!("dumped {name}: {} {} inliers, {ms:.1} ms/pair", g.config, g.inlier_matches.len());
        }
    }
}
