//! Depth-map consistency between two views: the check that depth maps agree with the model.
//!
//! For a pixel `p_i` of view i with depth `z_i`: `X = world_from_cam_i · z_i · (cam_from_img(p_i), 1)`,
//! `p_j = img_from_cam(cam_j_from_world · X)`. View j's depth at `p_j` is interpolated bilinearly in
//! *inverse* depth (exact on planes for perspective cameras: `1/z` is affine in the normalized image
//! coordinates there), `p_j` is lifted with it, `X' = world_from_cam_j · z_j(p_j) · (cam_from_img(p_j), 1)`,
//! and projected back: the error is `‖img_from_cam(cam_i_from_world · X') − p_i‖` in pixels of view i.
//! Pixels are skipped where X is behind camera j or leaves its image, where any of the four depth samples
//! around `p_j` is empty or they disagree by more than 2 % (a depth edge), and where the interpolated depth
//! differs from `X`'s own depth in j by more than 1 % (X is occluded in j).

use nalgebra::{Vector2, Vector3};

use gluemap_core::scene::{Camera, Rigid3};

/// A depth map on a `width × height` grid of a camera's image (see `SynthScene::render_depth` for
/// the sampling convention).
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    pub cam_from_world: Rigid3,
    pub depth: &'a [f32],
    pub width: u32,
    pub height: u32,
}

/// Reprojection errors (pixels) of every `stride`-th pixel of view i that is visible in view j.
pub fn reprojection_errors(camera: &Camera, vi: &DepthView<'_>, vj: &DepthView<'_>, stride: usize) -> Vec<f64> {
    let (sx, sy) = (camera.width as f64 / vi.width as f64, camera.height as f64 / vi.height as f64);
    let (sxj, syj) = (camera.width as f64 / vj.width as f64, camera.height as f64 / vj.height as f64);
    let world_from_i = vi.cam_from_world.inverse();
    let world_from_j = vj.cam_from_world.inverse();
    let mut errors = Vec::new();
    let (wi, wj, hj) = (vi.width as usize, vj.width as usize, vj.height as usize);
    for r in (0..vi.height as usize).step_by(stride.max(1)) {
        for c in (0..wi).step_by(stride.max(1)) {
            let z = vi.depth[r * wi + c] as f64;
            if z <= 0.0 {
                continue;
            }
            let p_i = Vector2::new((c as f64 + 0.5) * sx, (r as f64 + 0.5) * sy);
            let Ok(n) = camera.cam_from_img(&p_i) else { continue };
            let x_world = world_from_i.transform_point(&(Vector3::new(n.x, n.y, 1.0) * z));
            let x_j = vj.cam_from_world.transform_point(&x_world);
            if x_j.z <= 0.0 {
                continue;
            }
            let Some(p_j) = camera.img_from_cam(&x_j) else { continue };
            // Fractional grid index of p_j (grid pixel k is centred at (k + 0.5)·scale).
            let (gx, gy) = (p_j.x / sxj - 0.5, p_j.y / syj - 0.5);
            if !(gx >= 0.0 && gy >= 0.0) {
                continue;
            }
            let (x0, y0) = (gx.floor() as usize, gy.floor() as usize);
            if x0 + 1 >= wj || y0 + 1 >= hj {
                continue;
            }
            let d = |x: usize, y: usize| vj.depth[y * wj + x] as f64;
            let s = [d(x0, y0), d(x0 + 1, y0), d(x0, y0 + 1), d(x0 + 1, y0 + 1)];
            if s.iter().any(|&v| v <= 0.0) {
                continue;
            }
            let (lo, hi) = s.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &v| (lo.min(v), hi.max(v)));
            if hi > 1.02 * lo {
                continue;
            }
            let (fx, fy) = (gx - x0 as f64, gy - y0 as f64);
            let inv = (1.0 - fy) * ((1.0 - fx) / s[0] + fx / s[1]) + fy * ((1.0 - fx) / s[2] + fx / s[3]);
            let z_j = 1.0 / inv;
            if (z_j - x_j.z).abs() > 0.01 * x_j.z {
                continue;
            }
            let Ok(nj) = camera.cam_from_img(&p_j) else { continue };
            let x_back = world_from_j.transform_point(&(Vector3::new(nj.x, nj.y, 1.0) * z_j));
            let Some(p_back) = camera.img_from_cam(&vi.cam_from_world.transform_point(&x_back)) else { continue };
            errors.push((p_back - p_i).norm());
        }
    }
    errors
}

/// The median of a list (NaN-free), `None` if empty.
pub fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    values.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    Some(values[mid])
}
