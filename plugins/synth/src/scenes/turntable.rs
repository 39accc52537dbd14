//! `turntable`: an object-centric capture (CO3D-like). A cluster of textured objects on a
//! pedestal, cameras on a jittered ring around it at varying heights, all looking at the object.
//! With few views the overlap between neighbours is low (the paper's "low overlap" case).

use std::f64::consts::TAU;

use nalgebra::Vector3;
use rand::Rng;

use super::{look_at, rng, tex_seed, Builder, Lighting, SceneParts};
use crate::options::SceneOptions;
use crate::texture::Pattern;

/// Ring radius of the cameras (metres).
const RADIUS: f64 = 3.2;

pub(crate) fn build(opts: &SceneOptions) -> SceneParts {
    let mut b = Builder::default();
    let ground = b.material(Pattern::Tiles { size: 0.45 }, [0.55, 0.52, 0.48], tex_seed(opts, 1));
    b.quad(Vector3::zeros(), Vector3::x(), Vector3::y(), 8.0, 8.0, ground);

    let pedestal = b.material(Pattern::Stone { scale: 0.4, contrast: 0.5 }, [0.6, 0.58, 0.55], tex_seed(opts, 2));
    b.boxed(Vector3::new(0.0, 0.0, 0.2), 0.3, [0.55, 0.55, 0.2], pedestal);
    let label = b.material(Pattern::Poster, [0.8, 0.3, 0.2], tex_seed(opts, 3));
    b.cylinder(Vector3::new(0.15, 0.12, 0.4), 0.22, 0.55, label);
    let ball = b.material(Pattern::Stone { scale: 0.15, contrast: 0.8 }, [0.3, 0.5, 0.7], tex_seed(opts, 4));
    b.sphere(Vector3::new(-0.25, -0.22, 0.62), 0.22, ball);
    let wood = b.material(Pattern::Wood { width: 0.05 }, [0.65, 0.45, 0.28], tex_seed(opts, 5));
    b.boxed(Vector3::new(-0.2, 0.3, 0.58), 0.7, [0.16, 0.11, 0.18], wood);
    let poster = b.material(Pattern::Poster, [0.2, 0.6, 0.3], tex_seed(opts, 6));
    b.boxed(Vector3::new(0.3, -0.3, 0.5), -0.4, [0.12, 0.12, 0.1], poster);

    // A ring of background objects beyond the cameras, so every view sees some texture behind.
    // Each has its own texture seed: identical copies would add symmetries this kind is not about.
    let mut r = rng(opts, 1);
    for k in 0..16 {
        let bricks = b.material(Pattern::Brick { size: [0.24, 0.075] }, [0.6, 0.32, 0.25], tex_seed(opts, 700 + k));
        let stones =
            b.material(Pattern::Stone { scale: 0.5, contrast: 0.6 }, [0.5, 0.55, 0.5], tex_seed(opts, 800 + k));
        let a = TAU * (k as f64 + r.random_range(-0.3..0.3)) / 16.0;
        let d = r.random_range(5.0..6.5);
        let c = Vector3::new(d * a.cos(), d * a.sin(), 0.0);
        let h = r.random_range(0.4..1.6);
        if k % 2 == 0 {
            b.boxed(c + Vector3::new(0.0, 0.0, h), a + r.random_range(-0.5..0.5), [0.5, 0.4, h], bricks);
        } else {
            b.sphere(c + Vector3::new(0.0, 0.0, 0.3), r.random_range(0.4..0.8), stones);
        }
    }

    let mut r = rng(opts, 2);
    let n = opts.num_images;
    let target = Vector3::new(0.0, 0.0, 0.5);
    let cams_from_world = (0..n)
        .map(|i| {
            let a = TAU * (i as f64 + r.random_range(-0.25..0.25)) / n as f64;
            let radius = RADIUS + r.random_range(-0.2..0.2);
            // Heights sweep between 1.0 and 2.2 m twice around the ring.
            let z = 1.6 + 0.6 * (2.0 * a).sin() + r.random_range(-0.1..0.1);
            let c = Vector3::new(radius * a.cos(), radius * a.sin(), z);
            let jitter = Vector3::new(r.random_range(-0.1..0.1), r.random_range(-0.1..0.1), r.random_range(-0.1..0.1));
            look_at(&c, &(target + jitter), &Vector3::z())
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
