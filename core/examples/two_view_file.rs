//! Runs `estimate_two_view_geometry` on pair files written by
//! `core/src/geometry/realdata_crosscheck.py` and prints one result line per pair.
//!
//! `cargo run -p gluemap-core --profile bench-fast --example two_view_file -- DIR`
//!
//! Pair file format (whitespace separated): `MODEL_ID W H PRIOR P1..Pk` for camera 1 and camera 2
//! (one line each), `N1 N2 M`, then `N1` lines `x y`, `N2` lines `x y`, `M` lines `i j`.
//! Output: `name config num_inliers ms qw qx qy qz tx ty tz` (pose `-` when none).

use std::time::Instant;

use gluemap_core::geometry::two_view::{estimate_two_view_geometry, TwoViewGeometryOptions};
use gluemap_core::scene::{Camera, CameraModelId};
use nalgebra::Vector2;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args().nth(1).ok_or("usage: two_view_file DIR")?;
    let mut files: Vec<_> = std::fs::read_dir(&dir)?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    files.retain(|p| p.extension().is_some_and(|e| e == "pair"));
    files.sort();
    // GLUEMAP_NO_SAMPSON_REFINE=1 turns the Sampson refinement off (for comparisons).
    let refine = std::env::var("GLUEMAP_NO_SAMPSON_REFINE").is_err();
    let opts =
        TwoViewGeometryOptions { compute_relative_pose: true, use_sampson_refinement: refine, ..Default::default() };
    for path in files {
        let text = std::fs::read_to_string(&path)?;
        let mut lines = text.lines();
        let mut cam = || -> Result<Camera, Box<dyn std::error::Error>> {
            let v: Vec<f64> = lines
                .next()
                .ok_or("missing camera line")?
                .split_whitespace()
                .map(|t| t.parse())
                .collect::<Result<_, _>>()?;
            let model = CameraModelId::from_id(v[0] as i32)?;
            let mut c = Camera::new(1, model, 1.0, v[1] as u64, v[2] as u64);
            c.has_prior_focal_length = v[3] != 0.0;
            c.params = v[4..].to_vec();
            Ok(c)
        };
        let (c1, c2) = (cam()?, cam()?);
        let head: Vec<usize> =
            lines.next().ok_or("missing counts")?.split_whitespace().map(|t| t.parse()).collect::<Result<_, _>>()?;
        let mut pts = |n: usize| -> Result<Vec<Vector2<f64>>, Box<dyn std::error::Error>> {
            (0..n)
                .map(|_| {
                    let v: Vec<f64> = lines
                        .next()
                        .ok_or("missing point")?
                        .split_whitespace()
                        .map(|t| t.parse())
                        .collect::<Result<_, _>>()?;
                    Ok(Vector2::new(v[0], v[1]))
                })
                .collect()
        };
        let p1 = pts(head[0])?;
        let p2 = pts(head[1])?;
        let matches: Vec<[u32; 2]> = (0..head[2])
            .map(|_| {
                let v: Vec<u32> = lines
                    .next()
                    .ok_or("missing match")?
                    .split_whitespace()
                    .map(|t| t.parse())
                    .collect::<Result<_, _>>()?;
                Ok::<_, Box<dyn std::error::Error>>([v[0], v[1]])
            })
            .collect::<Result<_, _>>()?;
        let t = Instant::now();
        let g = estimate_two_view_geometry(&c1, &p1, &c2, &p2, &matches, &opts);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let pose = g.cam2_from_cam1.map_or("-".to_string(), |p| {
            let q = p.quat_wxyz();
            let t = p.translation;
            format!("{} {} {} {} {} {} {}", q[0], q[1], q[2], q[3], t[0], t[1], t[2])
        });
        let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("?");
        println!("{name} {} {} {ms:.2} {pose}", g.config, g.inlier_matches.len());
    }
    Ok(())
}
