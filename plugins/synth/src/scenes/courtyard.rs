//! `courtyard`: four IDENTICAL facades around a square (the Doppelgangers case). One facade —
//! a textured wall with window ledges and a cornice — is built in a local frame and copied
//! under the rotations by 90°, 180° and 270° about the square's vertical axis; the paving is
//! four rotated copies of one quadrant, and the lighting has no sun, so the whole scene is
//! exactly invariant under those rotations (they are the scene's `symmetries`). Cameras walk a
//! loop around the centre looking outward at the facades.

use std::f64::consts::{FRAC_PI_2, TAU};

use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;

use gluemap_core::scene::Rigid3;

use super::{look_dir, rng, tex_seed, Builder, Lighting, SceneParts};
use crate::options::SceneOptions;
use crate::texture::Pattern;

/// Half the side of the square (metres) and the facade height.
const HALF: f64 = 12.0;
const HEIGHT: f64 = 12.0;
const PLINTH: f64 = 1.2;
const SPACING: [f64; 2] = [3.0, 2.8];
const WINDOW: [f64; 2] = [1.2, 1.6];

pub(crate) fn build(opts: &SceneOptions) -> SceneParts {
    let mut b = Builder::default();
    // One seed for every facade: identical textures.
    let facade = b.material(
        Pattern::Facade { spacing: SPACING, window: WINDOW, plinth: PLINTH },
        [0.78, 0.7, 0.58],
        tex_seed(opts, 11),
    );
    let stone = b.material(Pattern::Stone { scale: 0.3, contrast: 0.4 }, [0.8, 0.78, 0.72], tex_seed(opts, 12));
    let paving = b.material(Pattern::Tiles { size: 0.6 }, [0.55, 0.5, 0.45], tex_seed(opts, 13));

    // Facade 0: the plane y = +HALF facing −y; u = +x (so u × v = −y), v = +z.
    let start = b.primitives.len();
    b.quad(Vector3::new(0.0, HALF, 0.5 * HEIGHT), Vector3::x(), Vector3::z(), HALF, 0.5 * HEIGHT, facade);
    for i in 0..8 {
        for j in 0..4 {
            let u = 0.5 * SPACING[0] + i as f64 * SPACING[0] - HALF;
            let cy = PLINTH + 0.5 * SPACING[1] + j as f64 * SPACING[1];
            // A ledge below each window.
            b.boxed(Vector3::new(u, HALF - 0.12, cy - 0.5 * WINDOW[1] - 0.12), 0.0, [0.75, 0.12, 0.05], stone);
        }
    }
    // Cornice along the top.
    b.boxed(Vector3::new(0.0, HALF - 0.2, HEIGHT - 0.15), 0.0, [HALF, 0.2, 0.15], stone);
    // Paving quadrant x, y ∈ [0, HALF].
    b.quad(Vector3::new(0.5 * HALF, 0.5 * HALF, 0.0), Vector3::x(), Vector3::y(), 0.5 * HALF, 0.5 * HALF, paving);
    let end = b.primitives.len();
    let mut symmetries = Vec::new();
    for k in 1..4 {
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), k as f64 * FRAC_PI_2);
        b.copy_transformed(start, end, &rot, &Vector3::zeros());
        symmetries.push(Rigid3::new(rot, Vector3::zeros()));
    }

    let mut r = rng(opts, 1);
    let n = opts.num_images;
    let cams_from_world = (0..n)
        .map(|i| {
            let a = TAU * i as f64 / n as f64 + r.random_range(-0.02..0.02);
            let radius = 3.0 + r.random_range(-0.3..0.3);
            let c = Vector3::new(radius * a.cos(), radius * a.sin(), 1.6 + r.random_range(-0.1..0.1));
            let yaw = a + r.random_range(-0.15..0.15);
            look_dir(&c, yaw, 0.25 + r.random_range(-0.05..0.05))
        })
        .collect();
    let lighting = Lighting { sun: Vector3::z(), ambient: 0.55, diffuse: 0.0, sky: 0.45, ..Lighting::outdoor() };
    SceneParts { primitives: b.primitives, materials: b.materials, cams_from_world, symmetries, lighting }
}
