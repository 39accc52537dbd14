//! Covisibility of a star from its depth maps: the forward–backward depth-consistency test
//! (paper §3.2, reference-notes.md §7.4).
//!
//! # Model
//!
//! Every member `n` of a star has a depth map `D_n` (z-depth, star units) on a grid of
//! `w_n × h_n` pixels, its pose `T_n = cam_from_star` and a pinhole `K_n` at the grid's
//! resolution ([`DepthView::from_member`]: the member's focal length scaled to the grid,
//! principal point at the grid centre, what feedforward backbones report). Grid pixel
//! `(c, r)` is the continuous point `(c + 0.5, r + 0.5)` (COLMAP's convention,
//! [`crate::scene::pixel_center_from_index`]).
//!
//! * **World points**: `X_n(c, r) = T_n⁻¹ (K_n⁻¹ (c + ½, r + ½, 1)ᵀ · D_n(c, r))`, star frame.
//! * **Round trip** `r → n` at pixel `x` of `r`: `X = X_r(x)` is projected into `n`
//!   (`x_n = π(K_n T_n X)`), `n`'s world-point map is sampled bilinearly there (`Y`), and `Y` is
//!   projected back into `r`: `ε_{r→n}(x) = ‖x − π(K_r T_r Y)‖`. The pixel is consistent iff
//!   `ε < τ` (τ = 4 px at the backbone's resolution, the paper's value).
//! * **Raw overlap** `õ_{r→n}` = consistent pixels / evaluated pixels of `r` (the whole grid is
//!   the denominator, as the reference's `H·W`).
//! * **Symmetric overlap** `o⁰_{ij} = max(õ_{i→j}, õ_{j→i})`.
//! * **Transitive overlap** with the centre: `o_m = max over paths 0 → m of Π o⁰` (Dijkstra on
//!   `−log o⁰`), 1 for the centre and 0 when unreachable — the weight of the edge centre → m in
//!   rotation and similarity averaging.
//!
//! # Where this differs from the reference, and why
//!
//! * A projection behind the camera (`z ≤ 0`) is inconsistent. The reference divides by the
//!   signed depth with `|z|` clamped, so a point behind the camera is mirrored in front of it and
//!   may pass (reference-notes.md §7.4).
//! * A bilinear sample needs depth at all four neighbours; the reference samples zeros where a
//!   map has no depth (a zero world point: the star origin), which passes when the origin
//!   happens to project near the pixel.
//! * The reverse round trip, which the reference computes and never uses, is not computed.
//! * Only the rows `r ≠ 0` may be evaluated on a sub-grid (`stride`); the centre row, whose
//!   per-pixel mask seeds the virtual points ([`super::virtual_tracks`]), is always full.

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0)` also rejects NaN

use nalgebra::Vector3;

use crate::pipeline::stages::{DepthMap, StarMember};
use crate::scene::{pixel_center_from_index, Rigid3};

/// Options of [`star_covisibility`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CovisibilityOptions {
    /// Round-trip threshold τ in grid pixels (paper: 4 px at 518 px).
    pub threshold_px: f64,
    /// Rows other than the centre's are evaluated on every `stride`-th pixel in x and y (1 = all).
    pub stride: usize,
}

impl Default for CovisibilityOptions {
    fn default() -> Self {
        Self { threshold_px: 4.0, stride: 2 }
    }
}

/// One member's depth with the geometry to lift it to the star frame.
#[derive(Debug, Clone)]
pub struct DepthView<'a> {
    pub cam_from_star: Rigid3,
    /// Pinhole at the depth grid's resolution (grid pixels).
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub depth: &'a DepthMap,
}

impl<'a> DepthView<'a> {
    /// The view of a member of an image `image_width × image_height` (original pixels) whose
    /// backend reported `focal_length` (original pixels) and a depth map: `K` scaled to the
    /// grid, principal point at the grid centre. None without a usable depth map or focal.
    pub fn from_member(member: &'a StarMember, image_width: u64, image_height: u64) -> Option<Self> {
        let depth = member.depth.as_ref()?;
        let (w, h) = (depth.width as usize, depth.height as usize);
        if w == 0
            || h == 0
            || depth.depth.len() != w * h
            || image_width == 0
            || image_height == 0
            || !(member.focal_length.is_finite() && member.focal_length > 0.0)
        {
            return None;
        }
        let (sx, sy) = (w as f64 / image_width as f64, h as f64 / image_height as f64);
        Some(Self {
            cam_from_star: member.cam_from_star,
            fx: member.focal_length * sx,
            fy: member.focal_length * sy,
            cx: 0.5 * w as f64,
            cy: 0.5 * h as f64,
            depth,
        })
    }

    pub fn width(&self) -> usize {
        self.depth.width as usize
    }

    pub fn height(&self) -> usize {
        self.depth.height as usize
    }

    /// The camera-frame point of grid pixel `(c, r)` at depth `d`.
    pub fn unproject(&self, c: usize, r: usize, d: f64) -> Vector3<f64> {
        let [x, y] = pixel_center_from_index(c as f64, r as f64);
        Vector3::new((x - self.cx) / self.fx * d, (y - self.cy) / self.fy * d, d)
    }

    /// The continuous grid coordinate of a camera-frame point in front of the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<(f64, f64)> {
        if !(p.z > 0.0) {
            return None;
        }
        Some((self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

/// What [`star_covisibility`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct StarCovisibility {
    /// `N × N`, row-major: `raw[r·N + n] = õ_{r→n}` (0 on the diagonal).
    pub raw: Vec<f64>,
    /// Transitive overlap of every member with the centre (1 for the centre).
    pub overlap: Vec<f64>,
    /// Per centre grid pixel (row-major): consistent with at least one other member.
    pub center_covisible: Vec<bool>,
}

impl StarCovisibility {
    pub fn num_members(&self) -> usize {
        self.overlap.len()
    }

    /// `o⁰_{ij} = max(õ_{i→j}, õ_{j→i})`.
    pub fn symmetric(&self, i: usize, j: usize) -> f64 {
        let n = self.num_members();
        self.raw[i * n + j].max(self.raw[j * n + i])
    }
}

/// Star-frame points of a view's depth map (`None` where there is no depth).
fn world_points(view: &DepthView<'_>) -> Vec<Option<Vector3<f32>>> {
    let star_from_cam = view.cam_from_star.inverse();
    let (w, h) = (view.width(), view.height());
    let mut out = Vec::with_capacity(w * h);
    for r in 0..h {
        for c in 0..w {
            let d = view.depth.depth[r * w + c];
            out.push(
                (d.is_finite() && d > 0.0)
                    .then(|| star_from_cam.transform_point(&view.unproject(c, r, d as f64)).cast()),
            );
        }
    }
    out
}

/// Bilinear sample of a world-point map at the continuous grid coordinate `(u, v)`; None unless
/// all four neighbours have depth.
fn sample(points: &[Option<Vector3<f32>>], w: usize, h: usize, u: f64, v: f64) -> Option<Vector3<f64>> {
    let fx = (u - 0.5).clamp(0.0, (w - 1) as f64);
    let fy = (v - 0.5).clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
    let p00 = points[y0 * w + x0]?.cast::<f64>();
    let p10 = points[y0 * w + x1]?.cast::<f64>();
    let p01 = points[y1 * w + x0]?.cast::<f64>();
    let p11 = points[y1 * w + x1]?.cast::<f64>();
    Some((p00 * (1.0 - ax) + p10 * ax) * (1.0 - ay) + (p01 * (1.0 - ax) + p11 * ax) * ay)
}

/// Whether the round trip `r → n` of world point `x_star` (seen at grid point `(xr, yr)` of `r`)
/// comes back within `tau` pixels.
fn round_trip_ok(
    x_star: &Vector3<f64>,
    (xr, yr): (f64, f64),
    view_r: &DepthView<'_>,
    view_n: &DepthView<'_>,
    points_n: &[Option<Vector3<f32>>],
    tau: f64,
) -> bool {
    let Some((u, v)) = view_n.project(&view_n.cam_from_star.transform_point(x_star)) else { return false };
    let (wn, hn) = (view_n.width(), view_n.height());
    if !(u >= 0.0 && v >= 0.0 && u < wn as f64 && v < hn as f64) {
        return false;
    }
    let Some(y) = sample(points_n, wn, hn, u, v) else { return false };
    let Some((xb, yb)) = view_r.project(&view_r.cam_from_star.transform_point(&y)) else { return false };
    (xb - xr).hypot(yb - yr) < tau
}

/// Covisibility of a star (module docs). `views[0]` is the centre; every view needs depth.
pub fn star_covisibility(views: &[DepthView<'_>], options: &CovisibilityOptions) -> StarCovisibility {
    let n = views.len();
    let points: Vec<Vec<Option<Vector3<f32>>>> = views.iter().map(world_points).collect();
    let mut raw = vec![0.0; n * n];
    let (w0, h0) = if n > 0 { (views[0].width(), views[0].height()) } else { (0, 0) };
    let mut center_covisible = vec![false; w0 * h0];
    let tau = options.threshold_px;
    for r in 0..n {
        let stride = if r == 0 { 1 } else { options.stride.max(1) };
        let (w, h) = (views[r].width(), views[r].height());
        let mut evaluated = 0usize;
        let mut consistent = vec![0usize; n];
        for row in (0..h).step_by(stride) {
            for col in (0..w).step_by(stride) {
                evaluated += 1;
                let Some(x) = points[r][row * w + col] else { continue };
                let x = x.cast::<f64>();
                let [xr, yr] = pixel_center_from_index(col as f64, row as f64);
                for m in (0..n).filter(|&m| m != r) {
                    if round_trip_ok(&x, (xr, yr), &views[r], &views[m], &points[m], tau) {
                        consistent[m] += 1;
                        if r == 0 {
                            center_covisible[row * w + col] = true;
                        }
                    }
                }
            }
        }
        for m in 0..n {
            if m != r && evaluated > 0 {
                raw[r * n + m] = consistent[m] as f64 / evaluated as f64;
            }
        }
    }
    let overlap = transitive_overlap(n, |i, j| raw[i * n + j].max(raw[j * n + i]));
    StarCovisibility { raw, overlap, center_covisible }
}

/// `o_m = max over paths 0 → m of the product of edge overlaps` (Dijkstra on `−log o`, dense):
/// 1 for node 0, 0 where unreachable. `overlap(i, j)` must be symmetric and in [0, 1].
pub fn transitive_overlap(n: usize, overlap: impl Fn(usize, usize) -> f64) -> Vec<f64> {
    if n == 0 {
        return Vec::new();
    }
    let mut dist = vec![f64::INFINITY; n];
    let mut done = vec![false; n];
    dist[0] = 0.0;
    for _ in 0..n {
        let Some(u) = (0..n).filter(|&i| !done[i] && dist[i].is_finite()).min_by(|&a, &b| dist[a].total_cmp(&dist[b]))
        else {
            break;
        };
        done[u] = true;
        for v in (0..n).filter(|&v| !done[v]) {
            let o = overlap(u, v);
            if o > 0.0 {
                let d = dist[u] - o.min(1.0).ln();
                if d < dist[v] {
                    dist[v] = d;
                }
            }
        }
    }
    dist.iter().map(|d| (-d).exp()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    /// A fronto-parallel plane z = `depth` in the star frame seen by cameras translated along x.
    fn plane_view(x_offset: f64, w: u32, h: u32, depth: f64) -> (Rigid3, DepthMap) {
        let pose = Rigid3::new(UnitQuaternion::identity(), Vector3::new(-x_offset, 0.0, 0.0));
        let map = DepthMap {
            width: w,
            height: h,
            depth: vec![depth as f32; (w * h) as usize],
            confidence: vec![1.0; (w * h) as usize],
        };
        (pose, map)
    }

    fn views<'a>(maps: &'a [(Rigid3, DepthMap)], f: f64) -> Vec<DepthView<'a>> {
        maps.iter()
            .map(|(pose, d)| DepthView {
                cam_from_star: *pose,
                fx: f,
                fy: f,
                cx: 0.5 * d.width as f64,
                cy: 0.5 * d.height as f64,
                depth: d,
            })
            .collect()
    }

    #[test]
    fn overlap_of_shifted_views_of_a_plane_is_the_shared_footprint() {
        // 100 px wide, f = 100, plane at depth 10: the footprint is 10 units wide; a shift of
        // 2.5 units leaves 75 % shared, 5 units 50 %.
        let (w, h, f) = (100, 60, 100.0);
        let maps: Vec<_> = [0.0, 2.5, 5.0, 20.0].iter().map(|&x| plane_view(x, w, h, 10.0)).collect();
        let cov = star_covisibility(&views(&maps, f), &CovisibilityOptions { threshold_px: 1.0, stride: 1 });
        assert!((cov.raw[1] - 0.75).abs() < 0.02, "õ 0→1 = {}", cov.raw[1]);
        assert!((cov.raw[2] - 0.50).abs() < 0.02, "õ 0→2 = {}", cov.raw[2]);
        assert_eq!(cov.raw[3], 0.0, "no shared footprint");
        assert_eq!(cov.overlap[0], 1.0);
        assert!((cov.overlap[1] - 0.75).abs() < 0.02);
        // The far view shares nothing with anyone: unreachable, weight 0.
        assert_eq!(cov.overlap[3], 0.0);
        // Centre pixels seen by view 1 (the right 75 %) are marked.
        assert!(cov.center_covisible[30 * 100 + 90]);
        assert!(!cov.center_covisible[30 * 100 + 5]);
    }

    #[test]
    fn inconsistent_depth_fails_the_round_trip() {
        // Baseline 3 at depth 10 (f = 80, 80 px: a 10-unit footprint, 70 % shared). A member
        // whose depth says 15 puts the sampled point on the same ray 5 units too far: it comes
        // back f·b·(1/10 − 1/15) = 8 px off in the centre, beyond τ = 4.
        let (w, h, f) = (80, 60, 80.0);
        let mut maps: Vec<_> = [0.0, 3.0].iter().map(|&x| plane_view(x, w, h, 10.0)).collect();
        let good = star_covisibility(&views(&maps, f), &CovisibilityOptions::default());
        maps[1].1.depth.iter_mut().for_each(|d| *d = 15.0);
        let bad = star_covisibility(&views(&maps, f), &CovisibilityOptions::default());
        assert!((good.overlap[1] - 0.7).abs() < 0.03, "{}", good.overlap[1]);
        assert!(bad.overlap[1] < 0.01, "{}", bad.overlap[1]);
    }

    #[test]
    fn transitive_overlap_takes_the_best_product_path() {
        // 0–1 0.5, 1–2 0.8, 0–2 0.3: via 1 gives 0.4 > 0.3.
        let o = |i: usize, j: usize| match (i.min(j), i.max(j)) {
            (0, 1) => 0.5,
            (1, 2) => 0.8,
            (0, 2) => 0.3,
            _ => 0.0,
        };
        let t = transitive_overlap(4, o);
        assert_eq!(t[0], 1.0);
        assert!((t[1] - 0.5).abs() < 1e-12);
        assert!((t[2] - 0.4).abs() < 1e-12);
        assert_eq!(t[3], 0.0);
    }
}
