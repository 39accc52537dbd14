//! `street`: a long trajectory (LaMAR-like: a large view-graph radius). Buildings of varied
//! width, height and facade stand on both sides of a straight street; the camera walks along it
//! looking ahead with a slowly swinging yaw. The street's length grows with the number of
//! images (1.2 m per image), so 10,000-image scenes are a 12 km walk.

use nalgebra::Vector3;
use rand::Rng;

use super::{look_dir, rng, tex_seed, Builder, Lighting, SceneParts};
use crate::options::SceneOptions;
use crate::texture::Pattern;

/// Distance between consecutive camera positions (metres).
const STEP: f64 = 1.2;
/// Half the width of the street between the facades.
const HALF_WIDTH: f64 = 7.0;
const MARGIN: f64 = 40.0;

pub(crate) fn build(opts: &SceneOptions) -> SceneParts {
    let n = opts.num_images;
    let length = n as f64 * STEP + 2.0 * MARGIN;
    let (x0, x1) = (-MARGIN, length - MARGIN);
    let mut b = Builder::default();
    let asphalt = b.material(Pattern::Stone { scale: 0.5, contrast: 0.35 }, [0.32, 0.32, 0.33], tex_seed(opts, 41));
    let sidewalk = b.material(Pattern::Tiles { size: 0.4 }, [0.6, 0.58, 0.55], tex_seed(opts, 42));
    // Ground in 50 m pieces (keeps the BVH's boxes small).
    let mut x = x0;
    while x < x1 {
        let len = (x1 - x).min(50.0);
        let cx = x + 0.5 * len;
        b.quad(Vector3::new(cx, 0.0, 0.0), Vector3::x(), Vector3::y(), 0.5 * len, HALF_WIDTH - 2.0, asphalt);
        for s in [-1.0, 1.0] {
            b.quad(
                Vector3::new(cx, s * (HALF_WIDTH - 1.0), 0.12),
                Vector3::x(),
                Vector3::y(),
                0.5 * len,
                1.0,
                sidewalk,
            );
        }
        x += len;
    }
    let mut r = rng(opts, 1);
    for side in [-1.0f64, 1.0] {
        let mut x = x0;
        let mut k = 0u32;
        while x < x1 {
            let w = r.random_range(6.0..14.0);
            let h = r.random_range(6.0..18.0);
            let depth = 10.0;
            let seed = tex_seed(opts, 10_000 + 2 * k + (side > 0.0) as u32);
            let color = [r.random_range(0.5..0.9), r.random_range(0.45..0.85), r.random_range(0.4..0.8)];
            let spacing = [r.random_range(2.2..3.4), r.random_range(2.8..3.4)];
            let window = [r.random_range(0.9..1.5), r.random_range(1.2..1.8)];
            let facade = b.material(Pattern::Facade { spacing, window, plinth: r.random_range(0.8..1.6) }, color, seed);
            let center = Vector3::new(x + 0.5 * w, side * (HALF_WIDTH + 0.5 * depth), 0.5 * h);
            b.boxed(center, 0.0, [0.5 * w, 0.5 * depth, 0.5 * h], facade);
            x += w;
            k += 1;
        }
    }
    // Lamp posts and parked cars, each with its own texture seed (no accidental repeats: the
    // street's challenge is its length, not symmetry).
    let mut x = x0 + 5.0;
    let mut k = 0u32;
    while x < x1 {
        let side = if r.random_bool(0.5) { -1.0 } else { 1.0 };
        let metal =
            b.material(Pattern::Stone { scale: 0.2, contrast: 0.5 }, [0.3, 0.32, 0.3], tex_seed(opts, 1_000_000 + k));
        b.cylinder(Vector3::new(x, side * (HALF_WIDTH - 0.6), 0.12), 0.08, 4.5, metal);
        x += r.random_range(10.0..18.0);
        k += 1;
    }
    let mut x = x0 + 3.0;
    let mut k = 0u32;
    while x < x1 {
        if r.random_bool(0.6) {
            let side = if r.random_bool(0.5) { -1.0 } else { 1.0 };
            let c = [r.random_range(0.1..0.9), r.random_range(0.1..0.9), r.random_range(0.1..0.9)];
            let m = b.material(Pattern::Stone { scale: 0.3, contrast: 0.5 }, c, tex_seed(opts, 2_000_000 + k));
            k += 1;
            let c = Vector3::new(x, side * (HALF_WIDTH - 3.1), 0.0);
            b.boxed(c + Vector3::new(0.0, 0.0, 0.45), 0.0, [2.1, 0.9, 0.45], m);
            b.boxed(c + Vector3::new(-0.3, 0.0, 1.15), 0.0, [1.1, 0.8, 0.25], m);
        }
        x += r.random_range(5.0..9.0);
    }

    let mut r = rng(opts, 2);
    let cams_from_world = (0..n)
        .map(|i| {
            let s = i as f64;
            let c = Vector3::new(
                s * STEP,
                1.5 * (s * 0.02).sin() + r.random_range(-0.15..0.15),
                1.6 + r.random_range(-0.05..0.05),
            );
            let yaw = 0.45 * (s * std::f64::consts::TAU / 40.0).sin() + r.random_range(-0.05..0.05);
            look_dir(&c, yaw, 0.08 + r.random_range(-0.03..0.03))
        })
        .collect();
    SceneParts {
        primitives: b.primitives,
        materials: b.materials,
        cams_from_world,
        symmetries: Vec::new(),
        lighting: Lighting::outdoor(),
    }
}
