//! `apartment`: a row of similar rooms joined by doorways, seen by few images each (SMERF-like
//! low overlap plus symmetry). Room 0 — textured walls, wooden floor, furniture, two posters —
//! is copied shifted by the room pitch; each room then gets one poster of its own, so rooms are
//! *nearly* identical, and the room-to-room shifts are the scene's `symmetries`.
//! The number of rooms grows with the number of images (8 views per room, 2 to 64 rooms).

use std::f64::consts::TAU;

use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;

use gluemap_core::scene::Rigid3;

use super::{look_dir, rng, tex_seed, Builder, Lighting, SceneParts};
use crate::options::SceneOptions;
use crate::texture::Pattern;

/// Room pitch along x, half depth along y, height (metres).
const PITCH: f64 = 6.0;
const HY: f64 = 2.5;
const H: f64 = 2.8;
/// Door: half width and height.
const DOOR_HALF: f64 = 0.5;
const DOOR_H: f64 = 2.1;
/// Half the thickness of the wall between two rooms.
const WALL: f64 = 0.05;
const VIEWS_PER_ROOM: usize = 8;

pub fn num_rooms(num_images: usize) -> usize {
    num_images.div_ceil(VIEWS_PER_ROOM).clamp(2, 64)
}

/// A wall across x = `x` (between y = −HY and HY) with a doorway at |y| < DOOR_HALF.
fn wall_with_door(b: &mut Builder, x: f64, m: u32) {
    let p = |y: f64| Vector3::new(x, y, 0.0);
    b.wall(p(-HY), p(-DOOR_HALF), 0.0, H, m);
    b.wall(p(DOOR_HALF), p(HY), 0.0, H, m);
    b.wall(p(-DOOR_HALF), p(DOOR_HALF), DOOR_H, H, m);
    // Jambs and lintel underside close the gap inside the wall's thickness, which lies towards
    // the neighbouring room (−x for the west wall at x < 0, +x for the east wall).
    let side = if x < 0.0 { -1.0 } else { 1.0 };
    for y in [-DOOR_HALF, DOOR_HALF] {
        b.quad(Vector3::new(x + side * WALL, y, 0.5 * DOOR_H), Vector3::x(), Vector3::z(), WALL, 0.5 * DOOR_H, m);
    }
    b.quad(Vector3::new(x + side * WALL, 0.0, DOOR_H), Vector3::x(), Vector3::y(), WALL, DOOR_HALF, m);
}

pub(crate) fn build(opts: &SceneOptions) -> SceneParts {
    let rooms = num_rooms(opts.num_images);
    let mut b = Builder::default();
    let wall = b.material(Pattern::Stone { scale: 0.5, contrast: 0.8 }, [0.8, 0.76, 0.68], tex_seed(opts, 31));
    let floor = b.material(Pattern::Wood { width: 0.14 }, [0.6, 0.45, 0.3], tex_seed(opts, 32));
    let ceiling = b.material(Pattern::Plain { amplitude: 0.01 }, [0.92, 0.92, 0.92], tex_seed(opts, 33));
    let wood = b.material(Pattern::Wood { width: 0.08 }, [0.5, 0.35, 0.22], tex_seed(opts, 34));
    let fabric = b.material(Pattern::Stone { scale: 0.2, contrast: 0.5 }, [0.3, 0.35, 0.55], tex_seed(opts, 35));
    let books = b.material(Pattern::Poster, [0.5, 0.4, 0.3], tex_seed(opts, 36));

    // Room 0, centred at x = 0.
    let hx = 0.5 * PITCH;
    let start = b.primitives.len();
    b.wall(Vector3::new(-hx, -HY, 0.0), Vector3::new(hx, -HY, 0.0), 0.0, H, wall);
    b.wall(Vector3::new(hx, HY, 0.0), Vector3::new(-hx, HY, 0.0), 0.0, H, wall);
    wall_with_door(&mut b, -hx + WALL, wall);
    wall_with_door(&mut b, hx - WALL, wall);
    b.quad(Vector3::zeros(), Vector3::x(), Vector3::y(), hx, HY, floor);
    b.quad(Vector3::new(0.0, 0.0, H), Vector3::x(), Vector3::y(), hx, HY, ceiling);
    // Table, sofa, bookshelf.
    b.boxed(Vector3::new(-1.0, 1.2, 0.72), 0.0, [0.7, 0.45, 0.03], wood);
    for (dx, dy) in [(-0.6, -0.35), (0.6, -0.35), (-0.6, 0.35), (0.6, 0.35)] {
        b.cylinder(Vector3::new(-1.0 + dx, 1.2 + dy, 0.0), 0.03, 0.69, wood);
    }
    b.boxed(Vector3::new(1.2, -1.9, 0.4), 0.0, [1.0, 0.4, 0.4], fabric);
    b.boxed(Vector3::new(1.6, 2.25, 1.0), 0.0, [0.8, 0.2, 1.0], books);
    // Two posters shared by all rooms.
    for (k, (c, u)) in
        [(Vector3::new(-1.5, -HY + 0.01, 1.6), Vector3::x()), (Vector3::new(0.2, HY - 0.01, 1.6), -Vector3::x())]
            .into_iter()
            .enumerate()
    {
        let m = b.material(Pattern::Poster, [0.5, 0.5, 0.5], tex_seed(opts, 300 + k as u32));
        b.quad(c, u, Vector3::z(), 0.35, 0.5, m);
    }
    let end = b.primitives.len();
    let mut symmetries = Vec::new();
    for k in 1..rooms {
        let t = Vector3::new(k as f64 * PITCH, 0.0, 0.0);
        b.copy_transformed(start, end, &UnitQuaternion::identity(), &t);
    }
    for k in 1..rooms as i64 {
        for s in [k, -k] {
            symmetries.push(Rigid3::new(UnitQuaternion::identity(), Vector3::new(s as f64 * PITCH, 0.0, 0.0)));
        }
    }
    // One poster of its own per room (the "nearly" in nearly identical).
    for k in 0..rooms {
        let m = b.material(Pattern::Poster, [0.5, 0.5, 0.5], tex_seed(opts, 1000 + k as u32));
        b.quad(Vector3::new(k as f64 * PITCH - 0.8, HY - 0.01, 1.5), -Vector3::x(), Vector3::z(), 0.3, 0.4, m);
    }
    // Closets behind the two outer doors, so those doorways show a wall, not the void.
    for (x, dir) in [(-hx, -1.0), ((rooms as f64 - 0.5) * PITCH, 1.0)] {
        let back = x + dir * 1.0;
        b.wall(Vector3::new(back, -1.0, 0.0), Vector3::new(back, 1.0, 0.0), 0.0, H, wall);
        b.wall(Vector3::new(x, -1.0, 0.0), Vector3::new(back, -1.0, 0.0), 0.0, H, wall);
        b.wall(Vector3::new(x, 1.0, 0.0), Vector3::new(back, 1.0, 0.0), 0.0, H, wall);
        b.quad(Vector3::new(0.5 * (x + back), 0.0, 0.0), Vector3::x(), Vector3::y(), 0.5, 1.0, floor);
    }

    let mut r = rng(opts, 1);
    let n = opts.num_images;
    let cams_from_world = (0..n)
        .map(|i| {
            let room = i * rooms / n;
            let first = (room * n).div_ceil(rooms);
            let in_room = ((room + 1) * n).div_ceil(rooms) - first;
            let j = i - first;
            let xc = room as f64 * PITCH;
            let c = Vector3::new(
                xc + r.random_range(-1.8..1.8),
                r.random_range(-1.2..1.2),
                1.5 + r.random_range(-0.1..0.1),
            );
            let yaw = TAU * j as f64 / in_room.max(1) as f64 + r.random_range(-0.2..0.2);
            look_dir(&c, yaw, r.random_range(-0.2..0.05))
        })
        .collect();
    SceneParts {
        primitives: b.primitives,
        materials: b.materials,
        cams_from_world,
        symmetries,
        lighting: Lighting::indoor(),
    }
}
