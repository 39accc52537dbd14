//! `room`: indoors, mostly textureless (the paper's "low texture" case). Plain painted walls,
//! floor and ceiling with only a faint variation, a few posters, a plain table and a door.
//! Cameras stand near the middle and look around, so most views see bare wall.

use std::f64::consts::TAU;

use nalgebra::Vector3;
use rand::Rng;

use super::{look_dir, rng, tex_seed, Builder, Lighting, SceneParts};
use crate::options::SceneOptions;
use crate::texture::Pattern;

const HX: f64 = 3.5;
const HY: f64 = 2.5;
const H: f64 = 2.8;

pub(crate) fn build(opts: &SceneOptions) -> SceneParts {
    let mut b = Builder::default();
    let wall = b.material(Pattern::Plain { amplitude: 0.015 }, [0.85, 0.83, 0.78], tex_seed(opts, 21));
    let floor = b.material(Pattern::Plain { amplitude: 0.03 }, [0.5, 0.45, 0.4], tex_seed(opts, 22));
    let ceiling = b.material(Pattern::Plain { amplitude: 0.01 }, [0.92, 0.92, 0.92], tex_seed(opts, 23));
    let corners = [
        Vector3::new(-HX, -HY, 0.0),
        Vector3::new(HX, -HY, 0.0),
        Vector3::new(HX, HY, 0.0),
        Vector3::new(-HX, HY, 0.0),
    ];
    for k in 0..4 {
        b.wall(corners[k], corners[(k + 1) % 4], 0.0, H, wall);
    }
    b.quad(Vector3::zeros(), Vector3::x(), Vector3::y(), HX, HY, floor);
    b.quad(Vector3::new(0.0, 0.0, H), Vector3::x(), Vector3::y(), HX, HY, ceiling);
    let door = b.material(Pattern::Plain { amplitude: 0.02 }, [0.55, 0.42, 0.3], tex_seed(opts, 24));
    b.boxed(Vector3::new(1.5, -HY + 0.02, 1.05), 0.0, [0.45, 0.02, 1.05], door);
    let table = b.material(Pattern::Plain { amplitude: 0.02 }, [0.7, 0.7, 0.72], tex_seed(opts, 25));
    b.boxed(Vector3::new(-2.2, 1.6, 0.375), 0.0, [0.6, 0.4, 0.375], table);

    // Posters: on four of the walls' stretches, 0.6 × 0.85 m, 1 cm off the wall.
    let mut r = rng(opts, 1);
    let posters = [
        (Vector3::new(-1.0, HY - 0.01, 1.5), -Vector3::x()),
        (Vector3::new(HX - 0.01, 0.6, 1.4), Vector3::y()),
        (Vector3::new(0.5, -HY + 0.01, 1.6), Vector3::x()),
        (Vector3::new(-HX + 0.01, -0.8, 1.5), -Vector3::y()),
        (Vector3::new(1.8, HY - 0.01, 1.3), -Vector3::x()),
    ];
    for (k, (c, u)) in posters.iter().enumerate() {
        let m = b.material(Pattern::Poster, [0.5, 0.5, 0.5], tex_seed(opts, 100 + k as u32));
        let s = r.random_range(0.9..1.2);
        b.quad(*c, *u, Vector3::z(), 0.3 * s, 0.42 * s, m);
    }

    let mut r = rng(opts, 2);
    let n = opts.num_images;
    let cams_from_world = (0..n)
        .map(|i| {
            let c =
                Vector3::new(r.random_range(-1.5..1.5), r.random_range(-1.0..1.0), 1.5 + r.random_range(-0.15..0.15));
            let yaw = TAU * i as f64 / n as f64 + r.random_range(-0.1..0.1);
            look_dir(&c, yaw, r.random_range(-0.15..0.1))
        })
        .collect();
    SceneParts {
        primitives: b.primitives,
        materials: b.materials,
        cams_from_world,
        symmetries: Vec::new(),
        lighting: Lighting::indoor(),
    }
}
