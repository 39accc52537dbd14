//! Simulated feedforward depth: a GT z-depth map turned into what a backbone predicts.
//!
//! For a GT map `z` (grid of the member image, 0 = no surface) and the star scale `s`:
//!
//! 1. **Discontinuities**: pixel `p` is an edge pixel when a 4-neighbour `q` has
//!    `|z_p − z_q| > τ · min(z_p, z_q)` or exactly one of `z_p, z_q` is 0 (a silhouette).
//! 2. **Edge artefacts** (within `b = edge_bleed_px` pixels, Chebyshev distance, of an edge
//!    pixel): with `near`/`far` the smallest/largest positive `z` in the `(2b+1)²` window, a
//!    fraction `flying_pixel_fraction` of the band becomes *flying pixels*
//!    `near + u (far − near)`, `u ~ U(0, 1)` (also on empty pixels, which then get a depth);
//!    the band's other pixels on the far side (`z > (1 + τ) near`) take `near` (*bleeding*:
//!    the foreground fattens by up to `b` pixels, as upsampled patch features do).
//! 3. **Multiplicative noise**: `D = s · z' · exp(F(u, v)) · (1 + σ_p N(0, 1))`, `F` the bilinear
//!    interpolation of a `(g + 1) × (g_h + 1)` grid of `N(0, σ_F²)` (low-frequency, spatially
//!    correlated: a backbone's depth is locally smooth but warped), `g = depth_field_cells`
//!    along the longer side.
//! 4. **Confidence** in (0, 1]: `c = far · edge`, `far = 1 / (1 + (z / 3 z_med)²)` (distant
//!    surfaces are less certain), `edge = 0.2` on artefact pixels, else `min(1, (d + 1) / (b + 2))`
//!    within the band (`d` the distance to the nearest edge), else 1. 0 where `D = 0`.

use gluemap_core::estimators::star_simulation::gaussian;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::options::NoiseModel;

/// A simulated depth map with its confidence (row-major, `width × height`).
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedDepth {
    pub depth: Vec<f32>,
    pub confidence: Vec<f32>,
    /// Pixels changed by an edge artefact (bleeding or flying).
    pub artefacts: usize,
}

/// The depth-grid size of an image: the longer side becomes `max_side`, the other is scaled
/// and rounded (at least 1). Images already smaller keep their size.
pub fn depth_grid_size(width: u64, height: u64, max_side: u32) -> (u32, u32) {
    let long = width.max(height) as f64;
    if long <= max_side as f64 {
        return (width as u32, height as u32);
    }
    let k = max_side as f64 / long;
    (((width as f64 * k).round() as u32).max(1), ((height as f64 * k).round() as u32).max(1))
}

fn is_edge(z: &[f32], w: usize, h: usize, x: usize, y: usize, tau: f32) -> bool {
    let zp = z[y * w + x];
    let check = |xq: usize, yq: usize| {
        let zq = z[yq * w + xq];
        if (zp > 0.0) != (zq > 0.0) {
            return true;
        }
        zp > 0.0 && (zp - zq).abs() > tau * zp.min(zq)
    };
    (x > 0 && check(x - 1, y))
        || (x + 1 < w && check(x + 1, y))
        || (y > 0 && check(x, y - 1))
        || (y + 1 < h && check(x, y + 1))
}

/// Simulates the backbone's depth of one member (see the module docs). `scale` is the star's
/// `s_l`; `rng` is the member's own stream.
pub fn simulate_depth(
    z: &[f32],
    width: u32,
    height: u32,
    scale: f64,
    noise: &NoiseModel,
    rng: &mut ChaCha8Rng,
) -> SimulatedDepth {
    let (w, h) = (width as usize, height as usize);
    assert_eq!(z.len(), w * h, "depth grid size");
    let tau = noise.edge_threshold_rel as f32;
    let b = noise.edge_bleed_px as usize;

    // Distance (Chebyshev, ≤ b + 1) to the nearest edge pixel; u32::MAX = beyond.
    let edge: Vec<bool> = (0..w * h).map(|i| is_edge(z, w, h, i % w, i / w, tau)).collect();
    let band = b.max(1);
    let mut dist = vec![u32::MAX; w * h];
    for y in 0..h {
        for x in 0..w {
            if !edge[y * w + x] {
                continue;
            }
            for yy in y.saturating_sub(band)..(y + band + 1).min(h) {
                for xx in x.saturating_sub(band)..(x + band + 1).min(w) {
                    let d = (xx.abs_diff(x)).max(yy.abs_diff(y)) as u32;
                    let slot = &mut dist[yy * w + xx];
                    *slot = (*slot).min(d);
                }
            }
        }
    }

    // Edge artefacts.
    let mut zz: Vec<f32> = z.to_vec();
    let mut artefact = vec![false; w * h];
    let mut artefacts = 0;
    if b > 0 {
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if dist[i] as usize > b {
                    continue;
                }
                let (mut near, mut far) = (f32::INFINITY, 0f32);
                for yy in y.saturating_sub(b)..(y + b + 1).min(h) {
                    for xx in x.saturating_sub(b)..(x + b + 1).min(w) {
                        let v = z[yy * w + xx];
                        if v > 0.0 {
                            near = near.min(v);
                            far = far.max(v);
                        }
                    }
                }
                if far <= 0.0 {
                    continue;
                }
                if rng.random::<f64>() < noise.flying_pixel_fraction {
                    zz[i] = near + rng.random::<f32>() * (far - near);
                    artefact[i] = true;
                } else if z[i] > (1.0 + tau) * near {
                    zz[i] = near;
                    artefact[i] = true;
                }
                artefacts += artefact[i] as usize;
            }
        }
    }

    // Low-frequency field on a (gx + 1) × (gy + 1) grid.
    let cells = noise.depth_field_cells.max(1) as usize;
    let (gx, gy) = if w >= h {
        (cells, ((cells * h) as f64 / w as f64).ceil().max(1.0) as usize)
    } else {
        (((cells * w) as f64 / h as f64).ceil().max(1.0) as usize, cells)
    };
    let field: Vec<f64> = if noise.depth_field_rel > 0.0 {
        (0..(gx + 1) * (gy + 1)).map(|_| noise.depth_field_rel * gaussian(rng)).collect()
    } else {
        Vec::new()
    };

    let mut positive: Vec<f32> = z.iter().copied().filter(|&v| v > 0.0).collect();
    let z_med = if positive.is_empty() {
        1.0
    } else {
        let k = positive.len() / 2;
        *positive.select_nth_unstable_by(k, f32::total_cmp).1
    };
    let mut depth = vec![0f32; w * h];
    let mut confidence = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let v = zz[i];
            if v <= 0.0 {
                continue;
            }
            let mut d = scale * v as f64;
            if !field.is_empty() {
                let fx = (x as f64 + 0.5) / w as f64 * gx as f64;
                let fy = (y as f64 + 0.5) / h as f64 * gy as f64;
                let (x0, y0) = ((fx.floor() as usize).min(gx - 1), (fy.floor() as usize).min(gy - 1));
                let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
                let g = |cx: usize, cy: usize| field[cy * (gx + 1) + cx];
                let f = (1.0 - ay) * ((1.0 - ax) * g(x0, y0) + ax * g(x0 + 1, y0))
                    + ay * ((1.0 - ax) * g(x0, y0 + 1) + ax * g(x0 + 1, y0 + 1));
                d *= f.exp();
            }
            if noise.depth_noise_rel > 0.0 {
                d *= (1.0 + noise.depth_noise_rel * gaussian(rng)).max(0.05);
            }
            depth[i] = d as f32;
            let far = 1.0 / (1.0 + (v / (3.0 * z_med)).powi(2));
            let edge_term = if artefact[i] {
                0.2
            } else if (dist[i] as usize) <= b {
                ((dist[i] as f32 + 1.0) / (b as f32 + 2.0)).min(1.0)
            } else {
                1.0
            };
            confidence[i] = far * edge_term;
        }
    }
    SimulatedDepth { depth, confidence, artefacts }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A 40 × 30 map: background at 10, a foreground square at 2, a hole (0) in one corner.
    fn step_map() -> Vec<f32> {
        let (w, h) = (40, 30);
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if x < 4 && y < 4 {
                    0.0
                } else if (10..25).contains(&x) && (8..20).contains(&y) {
                    2.0
                } else {
                    10.0
                }
            })
            .collect()
    }

    #[test]
    fn exact_model_scales_only() {
        let z = step_map();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let out = simulate_depth(&z, 40, 30, 3.5, &NoiseModel::exact(), &mut rng);
        assert_eq!(out.artefacts, 0);
        for (d, z) in out.depth.iter().zip(&z) {
            assert_eq!(*d, (3.5 * *z as f64) as f32);
        }
        assert!(out.confidence.iter().zip(&z).all(|(c, z)| (*c > 0.0) == (*z > 0.0) && *c <= 1.0));
    }

    #[test]
    fn artefacts_sit_at_discontinuities_and_lower_confidence() {
        let z = step_map();
        let noise = NoiseModel { edge_bleed_px: 2, flying_pixel_fraction: 0.5, ..NoiseModel::exact() };
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let out = simulate_depth(&z, 40, 30, 1.0, &noise, &mut rng);
        assert!(out.artefacts > 20, "{}", out.artefacts);
        let w = 40usize;
        for (i, &zi) in z.iter().enumerate() {
            let (x, y) = (i % w, i / w);
            if out.depth[i] != zi {
                // Only within 2 pixels of the square's border or the hole.
                let near_square =
                    (8..27).contains(&x) && (6..22).contains(&y) && !((12..23).contains(&x) && (10..18).contains(&y));
                let near_hole = x < 7 && y < 7;
                assert!(near_square || near_hole, "artefact at ({x}, {y})");
                assert!(out.confidence[i] <= 0.2 + 1e-6);
            }
        }
        // Far from every edge: untouched and fully confident up to the distance term.
        let i = 28 * w + 35;
        assert_eq!(out.depth[i], 10.0);
        assert!(out.confidence[i] > 0.5);
    }

    #[test]
    fn multiplicative_noise_has_the_configured_spread() {
        let z = vec![5.0f32; 200 * 150];
        let noise = NoiseModel { depth_noise_rel: 0.02, ..NoiseModel::exact() };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let out = simulate_depth(&z, 200, 150, 2.0, &noise, &mut rng);
        let rel: Vec<f64> = out.depth.iter().map(|d| *d as f64 / 10.0 - 1.0).collect();
        let sd = (rel.iter().map(|r| r * r).sum::<f64>() / rel.len() as f64).sqrt();
        assert!((sd - 0.02).abs() < 0.002, "{sd}");
        let noise = NoiseModel { depth_field_rel: 0.1, ..NoiseModel::exact() };
        let out = simulate_depth(&z, 200, 150, 1.0, &noise, &mut rng);
        // Correlated: neighbouring pixels differ far less than the field's spread.
        let step = (out.depth[1] - out.depth[0]).abs();
        let spread = out.depth.iter().fold(0f32, |m, d| m.max((d - 5.0).abs()));
        assert!(spread > 0.05 && step < 0.05 * spread, "{step} {spread}");
    }

    #[test]
    fn grid_size_keeps_aspect() {
        assert_eq!(depth_grid_size(640, 480, 518), (518, 389));
        assert_eq!(depth_grid_size(480, 640, 518), (389, 518));
        assert_eq!(depth_grid_size(320, 240, 518), (320, 240));
    }
}
