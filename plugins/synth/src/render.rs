//! The colour renderer: ray casting with edge supersampling (`s × s`), band-limited procedural
//! textures, Lambert + ambient + sky shading, then the image degradations of the options
//! (exposure change, Gaussian blur, Gaussian noise) and 8-bit quantization.
//!
//! Per sample: the camera-frame direction `(x, y, 1)` of the sample's image point comes from
//! core's `cam_from_img` (so every camera model and its distortion is handled by the same code
//! as the rest of gluemap), precomputed once per camera in a [`RayTable`]; the world ray is
//! `R_world_from_cam · (x, y, 1)` from the camera centre, whose hit parameter is the z-depth.
//! The colour is `albedo(uv, footprint) · shade(n)` with the pixel footprint on the surface
//! `w = t·‖(x, y, 1)‖ / (f · k · max(|n·d̂|, 0.1))` (metres per sample, `k` = 1 for the pixel-centre
//! sample, `s` for edge subsamples), which band-limits the
//! texture (see [`crate::texture`]). Output is gamma-encoded: `255 · clamp(g·c)^(1/2.2)`.
//!
//! Rows are rendered in parallel (rayon); the inner loop allocates nothing. Every random
//! choice (exposure, noise) comes from a generator seeded by the scene seed, the image id and
//! the row, so the result does not depend on the thread schedule.

use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use gluemap_core::scene::{Camera, ImageId};

use crate::texture::Rgb;
use crate::{SynthError, SynthScene};

/// The camera-frame ray directions `(x, y)` (meaning `(x, y, 1)`) of every sample of a camera:
/// first the `W·H` pixel centres (used for the depth map), then `s²` subsamples per pixel
/// (row-major pixels, subsamples row-major inside). NaN marks a sample whose distortion could not
/// be inverted.
#[derive(Debug, Clone, PartialEq)]
pub struct RayTable {
    pub width: usize,
    pub height: usize,
    pub supersample: usize,
    centers: Vec<[f64; 2]>,
    samples: Vec<[f64; 2]>,
}

impl RayTable {
    pub fn new(camera: &Camera, supersample: u32) -> Self {
        let (w, h, s) = (camera.width as usize, camera.height as usize, supersample.max(1) as usize);
        let lift = |x: f64, y: f64| match camera.cam_from_img(&Vector2::new(x, y)) {
            Ok(n) => [n.x, n.y],
            Err(_) => [f64::NAN, f64::NAN],
        };
        let mut centers = vec![[0.0; 2]; w * h];
        centers.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
            for (c, out) in row.iter_mut().enumerate() {
                *out = lift(c as f64 + 0.5, r as f64 + 0.5);
            }
        });
        let mut samples = vec![[0.0; 2]; w * h * s * s];
        samples.par_chunks_mut(w * s * s).enumerate().for_each(|(r, row)| {
            for c in 0..w {
                for sy in 0..s {
                    for sx in 0..s {
                        let x = c as f64 + (sx as f64 + 0.5) / s as f64;
                        let y = r as f64 + (sy as f64 + 0.5) / s as f64;
                        row[(c * s + sy) * s + sx] = lift(x, y);
                    }
                }
            }
        });
        Self { width: w, height: h, supersample: s, centers, samples }
    }
}

/// One rendered view.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedView {
    pub width: usize,
    pub height: usize,
    /// 8-bit RGB, row-major.
    pub rgb: Vec<u8>,
    /// z-depth at the pixel centres, 0 = no surface (same values as `SynthScene::render_depth`
    /// at the camera's own size).
    pub depth: Vec<f32>,
}

impl RenderedView {
    /// 255 where the pixel centre sees a surface, else 0.
    pub fn mask(&self) -> Vec<u8> {
        self.depth.iter().map(|&z| if z > 0.0 { 255 } else { 0 }).collect()
    }
}

/// A generator for one purpose of one image (and row): independent of the thread schedule.
fn image_rng(seed: u64, image_id: ImageId, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed ^ (image_id as u64).wrapping_mul(0xa076_1d64_78bd_642f));
    r.set_stream(stream);
    r
}

/// A standard normal draw (Box–Muller).
fn normal(r: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - r.random::<f64>();
    let u2: f64 = r.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The exposure gain of an image: `exp(jitter · N(0, 1))`.
pub fn exposure_gain(scene: &SynthScene, image_id: ImageId) -> f64 {
    let j = scene.options.exposure_jitter;
    if j == 0.0 {
        return 1.0;
    }
    (j * normal(&mut image_rng(scene.options.seed, image_id, 1 << 40))).exp()
}

impl SynthScene {
    /// The colour of a hit: the albedo at the hit times the lighting; `pixel_angle` is the angle
    /// (radians) one sample covers, which sets the texture's band limit.
    #[inline]
    fn shade_hit(&self, hit: &crate::Hit, dir: &Vector3<f64>, pixel_angle: f64) -> Rgb {
        let dn = dir.norm();
        let cos = (hit.normal.dot(dir) / dn).abs().max(0.1);
        let footprint = hit.t * dn * pixel_angle / cos;
        let m = &self.geometry.materials[hit.material as usize];
        let a = m.albedo(hit.uv, footprint);
        let l = &self.lighting;
        let k = l.ambient
            + l.diffuse * (hit.normal.dot(&l.sun).max(0.0) as f32)
            + l.sky * (0.5 * (1.0 + hit.normal.z) as f32);
        [a[0] * k, a[1] * k, a[2] * k]
    }

    /// The colour of a ray that hits nothing: a vertical gradient.
    #[inline]
    fn background(&self, dir: &Vector3<f64>) -> Rgb {
        let up = (dir.z / dir.norm()).clamp(0.0, 1.0) as f32;
        let [hi, lo] = self.lighting.background;
        let t = (2.0 * up).min(1.0);
        [lo[0] + (hi[0] - lo[0]) * t, lo[1] + (hi[1] - lo[1]) * t, lo[2] + (hi[2] - lo[2]) * t]
    }

    /// Renders image `image_id` at the camera's size with the rays of `table` (built for this
    /// scene's camera: see [`RayTable::new`]).
    ///
    /// Anti-aliasing is split by cause: texture detail is band-limited analytically (one sample
    /// per pixel suffices inside a surface), geometric edges are supersampled — a pixel whose
    /// centre sees a different primitive than one of its 4-neighbours gets the mean of `s × s`
    /// samples. That costs ~1.1 rays per pixel instead of `s² + 1`.
    pub fn render_view(&self, image_id: ImageId, table: &RayTable) -> Result<RenderedView, SynthError> {
        let view = self.view_rays(image_id)?;
        let camera = self.camera();
        let (w, h, s) = (table.width, table.height, table.supersample);
        if (w as u64, h as u64) != (camera.width, camera.height) {
            return Err(SynthError::BadOption {
                option: "ray table",
                problem: format!("built for {w}x{h}, the camera is {}x{}", camera.width, camera.height),
            });
        }
        let pixel_angle = 1.0 / camera.mean_focal_length();
        let gain = exposure_gain(self, image_id) as f32;
        const NONE: u32 = u32::MAX;
        let mut linear = vec![0f32; w * h * 3];
        let mut depth = vec![0f32; w * h];
        let mut prim = vec![NONE; w * h];
        // Pass 1: one ray through each pixel centre: depth, primitive, colour.
        linear.par_chunks_mut(w * 3).zip(depth.par_chunks_mut(w)).zip(prim.par_chunks_mut(w)).enumerate().for_each(
            |(r, ((row, drow), prow))| {
                for c in 0..w {
                    let n = table.centers[r * w + c];
                    if !n[0].is_finite() {
                        continue;
                    }
                    let dir = view.world_from_cam * Vector3::new(n[0], n[1], 1.0);
                    let col = match self.geometry.cast_ray(&view.center, &dir) {
                        Some(hit) => {
                            drow[c] = hit.t as f32;
                            prow[c] = hit.primitive;
                            self.shade_hit(&hit, &dir, pixel_angle)
                        }
                        None => self.background(&dir),
                    };
                    row[3 * c..3 * c + 3].copy_from_slice(&col);
                }
            },
        );
        // Pass 2: supersample the pixels on a geometric edge.
        if s > 1 {
            let inv_ss = 1.0 / (s * s) as f32;
            let sub_angle = pixel_angle / s as f64;
            let prim = &prim;
            linear.par_chunks_mut(w * 3).enumerate().for_each(|(r, row)| {
                for c in 0..w {
                    let p = prim[r * w + c];
                    let edge = (c > 0 && prim[r * w + c - 1] != p)
                        || (c + 1 < w && prim[r * w + c + 1] != p)
                        || (r > 0 && prim[(r - 1) * w + c] != p)
                        || (r + 1 < h && prim[(r + 1) * w + c] != p);
                    if !edge {
                        continue;
                    }
                    let mut acc = [0f32; 3];
                    let base = (r * w + c) * s * s;
                    for n in &table.samples[base..base + s * s] {
                        if !n[0].is_finite() {
                            continue;
                        }
                        let dir = view.world_from_cam * Vector3::new(n[0], n[1], 1.0);
                        let col = match self.geometry.cast_ray(&view.center, &dir) {
                            Some(hit) => self.shade_hit(&hit, &dir, sub_angle),
                            None => self.background(&dir),
                        };
                        acc[0] += col[0];
                        acc[1] += col[1];
                        acc[2] += col[2];
                    }
                    for k in 0..3 {
                        row[3 * c + k] = acc[k] * inv_ss;
                    }
                }
            });
        }
        let o = &self.options;
        if o.blur_sigma > 0.0 {
            gaussian_blur(&mut linear, w, h, o.blur_sigma);
        }
        let mut rgb = vec![0u8; w * h * 3];
        let (sigma, seed) = (o.noise_sigma, o.seed);
        let gamma = gamma_table();
        rgb.par_chunks_mut(w * 3).zip(linear.par_chunks(w * 3)).enumerate().for_each(|(r, (out, lin))| {
            let mut rng = (sigma > 0.0).then(|| image_rng(seed, image_id, r as u64));
            for (o8, &v) in out.iter_mut().zip(lin) {
                let mut x = gamma.encode(v * gain);
                if let Some(rng) = rng.as_mut() {
                    x += sigma * normal(rng);
                }
                *o8 = x.round().clamp(0.0, 255.0) as u8;
            }
        });
        Ok(RenderedView { width: w, height: h, rgb, depth })
    }
}

/// `255 · v^(1/2.2)` on `[0, 1]` by linear interpolation in a 4097-entry table (error below
/// 0.02 grey levels above v = 0.01, the darkest shaded albedo we produce; 4× faster than `powf`).
pub struct GammaTable {
    table: Vec<f64>,
}

const GAMMA_STEPS: usize = 4096;

impl GammaTable {
    #[inline]
    pub fn encode(&self, v: f32) -> f64 {
        let x = (v.clamp(0.0, 1.0) as f64) * GAMMA_STEPS as f64;
        let i = (x as usize).min(GAMMA_STEPS - 1);
        let f = x - i as f64;
        self.table[i] + (self.table[i + 1] - self.table[i]) * f
    }
}

fn gamma_table() -> &'static GammaTable {
    static TABLE: std::sync::OnceLock<GammaTable> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| GammaTable {
        table: (0..=GAMMA_STEPS).map(|i| 255.0 * (i as f64 / GAMMA_STEPS as f64).powf(1.0 / 2.2)).collect(),
    })
}

/// Separable Gaussian blur of an interleaved RGB float image, kernel radius ⌈3σ⌉, clamped edges.
pub fn gaussian_blur(img: &mut [f32], w: usize, h: usize, sigma: f64) {
    let radius = (3.0 * sigma).ceil() as i64;
    let mut kernel: Vec<f32> =
        (-radius..=radius).map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32).collect();
    let sum: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= sum);
    let mut tmp = vec![0f32; img.len()];
    // Horizontal pass: img → tmp.
    tmp.par_chunks_mut(w * 3).zip(img.par_chunks(w * 3)).for_each(|(out, row)| {
        for c in 0..w {
            let mut acc = [0f32; 3];
            for (k, &kv) in kernel.iter().enumerate() {
                let x = (c as i64 + k as i64 - radius).clamp(0, w as i64 - 1) as usize;
                for ch in 0..3 {
                    acc[ch] += kv * row[3 * x + ch];
                }
            }
            out[3 * c..3 * c + 3].copy_from_slice(&acc);
        }
    });
    // Vertical pass: tmp → img.
    img.par_chunks_mut(w * 3).enumerate().for_each(|(r, out)| {
        for (i, o) in out.iter_mut().enumerate() {
            let mut acc = 0f32;
            for (k, &kv) in kernel.iter().enumerate() {
                let y = (r as i64 + k as i64 - radius).clamp(0, h as i64 - 1) as usize;
                acc += kv * tmp[y * w * 3 + i];
            }
            *o = acc;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{build_scene, SceneKind, SceneOptions};

    #[test]
    fn view_depth_equals_render_depth_and_images_are_deterministic() {
        let opts = SceneOptions {
            num_images: 2,
            width: 64,
            height: 48,
            noise_sigma: 3.0,
            exposure_jitter: 0.2,
            blur_sigma: 0.7,
            camera_model: gluemap_core::scene::CameraModelId::OpenCv,
            ..SceneOptions::new(SceneKind::Turntable)
        };
        let s = build_scene(&opts).unwrap();
        let table = RayTable::new(s.camera(), 2);
        let v = s.render_view(2, &table).unwrap();
        assert_eq!(v.depth, s.render_depth(2, 64, 48));
        assert_eq!(v, s.render_view(2, &table).unwrap());
        // The image is not flat: textures reach the pixels.
        let mean = v.rgb.iter().map(|&x| x as f64).sum::<f64>() / v.rgb.len() as f64;
        let var = v.rgb.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / v.rgb.len() as f64;
        assert!(var.sqrt() > 10.0, "std {}", var.sqrt());
        // A different seed changes the noise.
        let s2 = build_scene(&SceneOptions { seed: 1, ..opts }).unwrap();
        assert_ne!(v.rgb, s2.render_view(2, &table).unwrap().rgb);
    }

    #[test]
    fn gamma_table_is_accurate() {
        let g = gamma_table();
        for k in 1..=1000 {
            let v = 0.01 + 0.99 * k as f32 / 1000.0;
            assert!((g.encode(v) - 255.0 * (v as f64).powf(1.0 / 2.2)).abs() < 0.02, "{v}");
        }
        assert_eq!(g.encode(0.0), 0.0);
        assert_eq!(g.encode(2.0), 255.0);
    }

    #[test]
    fn blur_preserves_a_constant_image() {
        let mut img = vec![0.5f32; 10 * 7 * 3];
        gaussian_blur(&mut img, 10, 7, 1.5);
        assert!(img.iter().all(|&v| (v - 0.5).abs() < 1e-6));
    }
}
