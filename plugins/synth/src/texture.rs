//! Procedural textures: deterministic functions of a surface point's coordinates `uv` (metres),
//! a seed and the pixel footprint, with detail at many scales so that SIFT finds many
//! distinctive features (and, on `Plain` walls, deliberately almost none).
//!
//! # Noise
//!
//! Value noise: lattice values `h(i, j) ∈ [0, 1)` from an integer hash of `(i, j, seed)`,
//! interpolated with the quintic fade `6s⁵ − 15s⁴ + 10s³` (Perlin 2002, "Improving noise").
//! Fractal sums (fBm) add octaves of doubling frequency and halving amplitude.
//!
//! # Anti-aliasing by analytic band-limiting
//!
//! Every evaluation receives the footprint `w` of the pixel on the surface (metres). An octave
//! of wavelength λ is weighted by `clamp(λ / (2w) − 1, 0, 1)`: it fades out before it falls below
//! the Nyquist limit of the pixel grid, so textures do not alias however far the surface is
//! (the same idea as "clamping" in Perlin & Hoffert 1989 / Lewis 1989). Sharp edges (bricks,
//! windows, poster shapes) are smoothed over the footprint with a linear ramp for the same reason.

/// An RGB colour, linear, components in `[0, 1]`.
pub type Rgb = [f32; 3];

/// What a surface looks like.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    pub pattern: Pattern,
    /// The base colour the pattern modulates.
    pub color: Rgb,
    /// Seed of every random choice of the pattern: equal seeds give identical surfaces.
    pub seed: u32,
}

/// The pattern families.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pattern {
    /// Uniform paint with a faint large-scale variation (`amplitude` ≈ 0.01–0.03): low texture.
    Plain { amplitude: f32 },
    /// Stone / plaster: fBm from `scale` metres down to the pixel footprint.
    Stone { scale: f64, contrast: f32 },
    /// Brick wall: `size = (brick length, course height)`, mortar joints, per-brick tone,
    /// fBm detail on every brick.
    Brick { size: [f64; 2] },
    /// Square paving tiles of `size` metres, each with its own tone and detail.
    Tiles { size: f64 },
    /// A poster: random coloured shapes, blobs and lines of "text" (glyph blocks) — very many
    /// distinctive corners and blobs.
    Poster,
    /// A facade: plaster fBm with a grid of dark windows (`spacing = (horizontal, vertical)`
    /// metres, `window` size), a brick plinth below `plinth` metres and signs.
    Facade { spacing: [f64; 2], window: [f64; 2], plinth: f64 },
    /// Wooden boards along u, `width` metres wide, with grain.
    Wood { width: f64 },
}

#[inline(always)]
fn hash3(x: i64, y: i64, seed: u32) -> u32 {
    // A 32-bit integer mix (Wellons' "lowbias32" style) over the three inputs.
    let mut h =
        (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841) ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= ((x >> 32) as u32).wrapping_mul(0x2c1b_3c6d) ^ ((y >> 32) as u32).wrapping_mul(0x297a_2d39);
    h ^= h >> 16;
    h = h.wrapping_mul(0x7feb_352d);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846c_a68b);
    h ^= h >> 16;
    h
}

/// Hash to `[0, 1)`.
#[inline(always)]
fn unit(h: u32) -> f32 {
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

#[inline(always)]
fn fade(s: f64) -> f64 {
    s * s * s * (s * (s * 6.0 - 15.0) + 10.0)
}

/// Value noise in `[0, 1)` at `(x, y)` lattice units.
#[inline]
pub fn value_noise(x: f64, y: f64, seed: u32) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i64, yf as i64);
    let (sx, sy) = (fade(x - xf) as f32, fade(y - yf) as f32);
    let v00 = unit(hash3(xi, yi, seed));
    let v10 = unit(hash3(xi + 1, yi, seed));
    let v01 = unit(hash3(xi, yi + 1, seed));
    let v11 = unit(hash3(xi + 1, yi + 1, seed));
    let a = v00 + (v10 - v00) * sx;
    let b = v01 + (v11 - v01) * sx;
    a + (b - a) * sy
}

/// Weight of an octave of wavelength `lambda` at footprint `w` (see the module docs).
#[inline(always)]
fn band_weight(lambda: f64, w: f64) -> f32 {
    ((lambda / (2.0 * w) - 1.0).clamp(0.0, 1.0)) as f32
}

/// Band-limited fBm, zero-mean, roughly in `[-0.5, 0.5]`: octaves from wavelength `largest`
/// down to `smallest` (or the footprint), amplitude ∝ wavelength^`roughness`.
#[inline]
pub fn fbm(u: f64, v: f64, largest: f64, smallest: f64, footprint: f64, seed: u32) -> f32 {
    let mut lambda = largest;
    let mut amp = 0.5f32;
    let mut sum = 0.0f32;
    let mut o = 0u32;
    while lambda >= smallest {
        let w = band_weight(lambda, footprint);
        if w <= 0.0 {
            break;
        }
        // Rotate each octave's lattice a little (and offset it) so that grid artefacts of
        // successive octaves do not line up.
        let (c, s) = (0.8, 0.6);
        let (ru, rv) = if o.is_multiple_of(2) { (u, v) } else { (c * u - s * v, s * u + c * v) };
        sum += w
            * amp
            * (value_noise(ru / lambda + o as f64 * 17.31, rv / lambda - o as f64 * 9.73, seed.wrapping_add(o)) - 0.5);
        lambda *= 0.5;
        amp *= 0.62;
        o += 1;
    }
    sum
}

/// A smoothed step: 0 below `edge − w/2`, 1 above `edge + w/2`, linear between (box-filtered edge).
#[inline(always)]
fn soft_step(edge: f64, x: f64, w: f64) -> f32 {
    if w <= 0.0 {
        return (x >= edge) as u8 as f32;
    }
    (((x - edge) / w + 0.5).clamp(0.0, 1.0)) as f32
}

/// Coverage of the interval `[a, b]` at `x` with a footprint `w`.
#[inline(always)]
fn soft_band(a: f64, b: f64, x: f64, w: f64) -> f32 {
    soft_step(a, x, w) * (1.0 - soft_step(b, x, w))
}

#[inline(always)]
fn mul(c: Rgb, k: f32) -> Rgb {
    [c[0] * k, c[1] * k, c[2] * k]
}

#[inline(always)]
fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

/// A hashed colour: hue from the hash, moderate saturation.
#[inline]
fn palette(h: u32) -> Rgb {
    let t = unit(h) * 6.0;
    let (r, g, b) = match t as u32 {
        0 => (1.0, t, 0.0),
        1 => (2.0 - t, 1.0, 0.0),
        2 => (0.0, 1.0, t - 2.0),
        3 => (0.0, 4.0 - t, 1.0),
        4 => (t - 4.0, 0.0, 1.0),
        _ => (1.0, 0.0, 6.0 - t),
    };
    let light = 0.25 + 0.6 * unit(h.rotate_left(13));
    let sat = 0.3 + 0.6 * unit(h.rotate_left(7));
    let grey = light;
    [grey + (r * light - grey) * sat, grey + (g * light - grey) * sat, grey + (b * light - grey) * sat]
}

impl Material {
    /// The albedo at surface coordinates `uv` (metres), pixel footprint `w` (metres).
    #[inline]
    pub fn albedo(&self, uv: [f64; 2], w: f64) -> Rgb {
        let [u, v] = uv;
        let seed = self.seed;
        match self.pattern {
            Pattern::Plain { amplitude } => mul(self.color, 1.0 + 2.0 * amplitude * fbm(u, v, 2.0, 0.5, w, seed)),
            Pattern::Stone { scale, contrast } => {
                let n = fbm(u, v, scale, 0.004, w, seed);
                let tint = fbm(u, v, scale * 4.0, scale, w, seed ^ 0x55);
                let c = mix(self.color, palette(seed.wrapping_mul(31)), (0.08 + 0.4 * tint).clamp(0.0, 0.3));
                mul(c, (1.0 + contrast * 2.0 * n).max(0.05))
            }
            Pattern::Brick { size: [bl, bh] } => brick(self.color, seed, u, v, bl, bh, w),
            Pattern::Tiles { size } => {
                let (i, j) = ((u / size).floor(), (v / size).floor());
                let (fu, fv) = (u - i * size, v - j * size);
                let joint = 0.012;
                let inside = soft_band(joint, size - joint, fu, w) * soft_band(joint, size - joint, fv, w);
                let h = hash3(i as i64, j as i64, seed);
                let tone = 0.7 + 0.5 * unit(h);
                let tile = mul(
                    mix(self.color, palette(h), 0.2),
                    tone * (1.0 + 1.2 * fbm(u, v, size * 0.5, 0.003, w, seed ^ h)),
                );
                mix(mul(self.color, 0.35), tile, inside)
            }
            Pattern::Poster => poster(self.color, seed, u, v, w),
            Pattern::Facade { spacing, window, plinth } => facade(self.color, seed, u, v, spacing, window, plinth, w),
            Pattern::Wood { width } => {
                let j = (v / width).floor();
                let h = hash3(j as i64, 7, seed);
                let fv = v - j * width;
                let gap = soft_band(0.004, width - 0.004, fv, w);
                let grain = fbm(u * 0.15 + unit(h) as f64 * 50.0, v * 3.0, 0.6, 0.003, w, seed ^ h);
                let tone = 0.75 + 0.4 * unit(h);
                mul(self.color, (tone * (1.0 + 1.5 * grain)) * (0.4 + 0.6 * gap))
            }
        }
    }
}

fn brick(color: Rgb, seed: u32, u: f64, v: f64, bl: f64, bh: f64, w: f64) -> Rgb {
    let row = (v / bh).floor();
    let shift = if (row as i64) % 2 == 0 { 0.0 } else { 0.5 * bl };
    let col = ((u + shift) / bl).floor();
    let fu = u + shift - col * bl;
    let fv = v - row * bh;
    let joint = 0.01;
    let inside = soft_band(joint, bl - joint, fu, w) * soft_band(joint, bh - joint, fv, w);
    let h = hash3(col as i64, row as i64, seed);
    let tone = 0.65 + 0.6 * unit(h);
    let brick = mul(mix(color, palette(h), 0.15), tone * (1.0 + 1.0 * fbm(u, v, 0.1, 0.003, w, seed ^ h)));
    let mortar = mul([0.75, 0.74, 0.7], 1.0 + 0.5 * fbm(u, v, 0.05, 0.003, w, seed ^ 0x77));
    mix(mortar, brick, inside)
}

fn poster(color: Rgb, seed: u32, u: f64, v: f64, w: f64) -> Rgb {
    // Background: a gradient between two hashed colours plus mid-scale blobs.
    let bg_a = palette(hash3(1, 2, seed));
    let bg_b = palette(hash3(3, 4, seed));
    let mut c = mix(bg_a, bg_b, (0.5 + 1.5 * fbm(u, v, 0.8, 0.2, w, seed)).clamp(0.0, 1.0));
    c = mix(c, color, 0.1);
    // Blobs: thresholded noise, soft-edged over the footprint.
    let blob = fbm(u, v, 0.25, 0.02, w, seed ^ 0xb10b);
    let cover = soft_step(0.12, blob as f64, (w * 4.0).min(0.2));
    c = mix(c, palette(hash3(5, 6, seed)), cover);
    // Discs and rectangles on a 0.12 m cell grid, one per cell at most.
    let cell = 0.12;
    let (ci, cj) = ((u / cell).floor(), (v / cell).floor());
    for dj in -1..=1 {
        for di in -1..=1 {
            let (i, j) = (ci as i64 + di, cj as i64 + dj);
            let h = hash3(i, j, seed ^ 0x5eed);
            if unit(h) < 0.45 {
                continue;
            }
            let cx = (i as f64 + unit(h.rotate_left(5)) as f64) * cell;
            let cy = (j as f64 + unit(h.rotate_left(11)) as f64) * cell;
            let r = (0.015 + 0.05 * unit(h.rotate_left(17)) as f64).min(cell);
            let (du, dv) = (u - cx, v - cy);
            let a = if h & 1 == 0 {
                1.0 - soft_step(r, (du * du + dv * dv).sqrt(), w)
            } else {
                soft_band(-r, r, du, w) * soft_band(-0.6 * r, 0.6 * r, dv, w)
            };
            if a > 0.0 {
                c = mix(c, palette(h.rotate_left(23)), a);
            }
        }
    }
    // "Text": rows of glyph blocks 2 cm high in the lower part of each 0.3 m band.
    let line_h = 0.03;
    let line = (v / line_h).floor();
    let hl = hash3(line as i64, 99, seed);
    if unit(hl) < 0.5 {
        let glyph_w = 0.012;
        let g = (u / glyph_w).floor();
        let hg = hash3(g as i64, line as i64, seed ^ 0x7e47);
        let (fu, fv) = (u - g * glyph_w, v - line * line_h);
        // A glyph: 2×3 sub-blocks, each on or off.
        let sub_u = ((fu / glyph_w) * 2.0).floor().clamp(0.0, 1.0) as u32;
        let sub_v = ((fv / (line_h * 0.7)) * 3.0).floor().clamp(0.0, 2.0) as u32;
        let bit = (hg >> (sub_u + 2 * sub_v)) & 1;
        let in_glyph = soft_band(0.001, glyph_w - 0.002, fu, w) * soft_band(0.002, line_h * 0.7, fv, w);
        if bit == 1 && unit(hg.rotate_left(3)) > 0.15 {
            let ink = if unit(hl.rotate_left(9)) < 0.5 { [0.05, 0.05, 0.06] } else { [0.95, 0.95, 0.9] };
            // Glyph detail is far below the footprint far away: fade it to its mean coverage.
            let fade_k = band_weight(glyph_w, w);
            c = mix(c, ink, in_glyph * (0.35 + 0.65 * fade_k));
        }
    }
    c
}

#[allow(clippy::too_many_arguments)]
fn facade(color: Rgb, seed: u32, u: f64, v: f64, spacing: [f64; 2], window: [f64; 2], plinth: f64, w: f64) -> Rgb {
    // Plaster with stains.
    let plaster = mul(color, 1.0 + 0.9 * fbm(u, v, 1.5, 0.004, w, seed) + 0.4 * fbm(u, v, 6.0, 1.5, w, seed ^ 3));
    let mut c = plaster;
    if v < plinth + w {
        let b = brick([0.55, 0.3, 0.22], seed ^ 0xb71c, u, v, 0.25, 0.08, w);
        c = mix(b, c, soft_step(plinth, v, w));
    }
    // Windows on a grid above the plinth.
    let (sx, sy) = (spacing[0], spacing[1]);
    let (i, j) = (((u - 0.5 * sx) / sx).round(), ((v - plinth - 0.5 * sy) / sy).round());
    if j >= 0.0 {
        let (cx, cy) = (0.5 * sx + i * sx, plinth + 0.5 * sy + j * sy);
        let (du, dv) = (u - cx, v - cy);
        let (hw, hh) = (0.5 * window[0], 0.5 * window[1]);
        let frame = soft_band(-hw - 0.08, hw + 0.08, du, w) * soft_band(-hh - 0.08, hh + 0.08, dv, w);
        let glass = soft_band(-hw, hw, du, w) * soft_band(-hh, hh, dv, w);
        let h = hash3(i as i64, j as i64, seed ^ 0xfe11);
        let frame_c = mul([0.9, 0.88, 0.82], 0.8 + 0.3 * unit(h));
        // Glass: dark, with a curtain (noise) on some windows and a mullion cross.
        let mut g = mul([0.12, 0.15, 0.2], 0.7 + 0.6 * unit(h.rotate_left(4)));
        if unit(h.rotate_left(9)) < 0.5 {
            g = mix(g, palette(h.rotate_left(15)), (0.45 + 1.5 * fbm(u, v, 0.3, 0.01, w, seed ^ h)).clamp(0.0, 0.8));
        }
        let mullion = soft_band(-0.03, 0.03, du, w).max(soft_band(-0.03, 0.03, dv, w));
        g = mix(g, frame_c, mullion);
        c = mix(c, frame_c, frame);
        c = mix(c, g, glass);
    }
    // Signs: a few poster-like panels between the windows of the ground floor band.
    let sign_cell = 3.0 * sx;
    let k = (u / sign_cell).floor();
    let hs = hash3(k as i64, 41, seed ^ 0x5167);
    if unit(hs) < 0.7 {
        let x0 = k * sign_cell + 0.2 * sx;
        let y0 = plinth + 0.1;
        let (sw, sh) = (0.8 * sx, 0.45 * plinth.max(0.6));
        let a = soft_band(x0, x0 + sw, u, w) * soft_band(y0 - sh, y0, v, w);
        if a > 0.0 {
            c = mix(c, poster(color, seed ^ hs, u, v, w), a);
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_and_in_range() {
        for i in 0..1000 {
            let (x, y) = (i as f64 * 0.731 - 300.0, i as f64 * -1.37 + 20.0);
            let n = value_noise(x, y, 5);
            assert!((0.0..1.0).contains(&n));
            assert_eq!(n, value_noise(x, y, 5));
        }
        assert_ne!(value_noise(0.3, 0.4, 1), value_noise(0.3, 0.4, 2));
    }

    #[test]
    fn octaves_below_the_footprint_vanish() {
        // With a footprint larger than every wavelength, fBm is exactly zero (fully filtered).
        assert_eq!(fbm(1.3, 2.7, 0.5, 0.01, 10.0, 3), 0.0);
        assert!(fbm(1.3, 2.7, 0.5, 0.01, 0.001, 3).abs() > 0.0);
    }

    #[test]
    fn every_pattern_gives_finite_colours() {
        let patterns = [
            Pattern::Plain { amplitude: 0.02 },
            Pattern::Stone { scale: 0.5, contrast: 0.6 },
            Pattern::Brick { size: [0.24, 0.075] },
            Pattern::Tiles { size: 0.5 },
            Pattern::Poster,
            Pattern::Facade { spacing: [3.0, 3.0], window: [1.2, 1.6], plinth: 1.0 },
            Pattern::Wood { width: 0.15 },
        ];
        for p in patterns {
            let m = Material { pattern: p, color: [0.6, 0.5, 0.4], seed: 9 };
            for i in 0..500 {
                let uv = [i as f64 * 0.0173, (i * 7 % 113) as f64 * 0.031];
                for w in [0.0005, 0.01, 1.0] {
                    let c = m.albedo(uv, w);
                    assert!(c.iter().all(|x| x.is_finite() && *x >= -0.01), "{p:?} {c:?}");
                }
            }
        }
    }
}
