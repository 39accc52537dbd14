//! Scene construction: geometry, materials, camera trajectories and symmetries of each kind.
//!
//! World frame: metres, z up. Cameras follow COLMAP (x right, y down, z forward); every pose
//! is built by [`look_at`]. Building a scene renders nothing and costs O(images + primitives),
//! so 10,000-image scenes are cheap.

mod apartment;
mod courtyard;
mod forward;
mod room;
mod street;
mod turntable;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use gluemap_core::scene::Rigid3;

use crate::geometry::{Cuboid, Cylinder, Disk, MaterialId, Primitive, Quad, Shape, Sphere};
use crate::options::{SceneKind, SceneOptions};
use crate::texture::{Material, Pattern, Rgb};

/// What a kind's builder returns: geometry, materials, poses and symmetries.
pub(crate) struct SceneParts {
    pub primitives: Vec<Primitive>,
    pub materials: Vec<Material>,
    pub cams_from_world: Vec<Rigid3>,
    pub symmetries: Vec<Rigid3>,
    pub lighting: Lighting,
}

/// Simple lighting: `shade = ambient + diffuse · max(0, n·sun) + sky · (1 + n_z) / 2`.
/// The sky term depends only on the normal's z, so it keeps rotations about z symmetric
/// (the courtyard uses no sun for that reason).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Unit direction towards the light.
    pub sun: Vector3<f64>,
    pub ambient: f32,
    pub diffuse: f32,
    pub sky: f32,
    /// Colour of rays that hit nothing (upper and lower end of a vertical gradient).
    pub background: [Rgb; 2],
}

impl Lighting {
    pub fn outdoor() -> Self {
        Self {
            sun: Vector3::new(0.45, 0.3, 0.84).normalize(),
            ambient: 0.35,
            diffuse: 0.45,
            sky: 0.25,
            background: [[0.55, 0.7, 0.9], [0.8, 0.85, 0.92]],
        }
    }
    pub fn indoor() -> Self {
        Self {
            sun: Vector3::new(-0.3, 0.5, 0.81).normalize(),
            ambient: 0.5,
            diffuse: 0.3,
            sky: 0.25,
            background: [[0.2, 0.2, 0.2], [0.3, 0.3, 0.3]],
        }
    }
}

pub(crate) fn build(opts: &SceneOptions) -> SceneParts {
    match opts.kind {
        SceneKind::Turntable => turntable::build(opts),
        SceneKind::Courtyard => courtyard::build(opts),
        SceneKind::Room => room::build(opts),
        SceneKind::Apartment => apartment::build(opts),
        SceneKind::Street => street::build(opts),
        SceneKind::Forward => forward::build(opts),
    }
}

/// A random generator for one purpose of one scene: the scene seed mixed with a stream tag, so
/// that e.g. the trajectory and the texture seeds do not shift when the other changes.
pub(crate) fn rng(opts: &SceneOptions, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x9e37_79b9_7f4a_7c15u64.wrapping_mul(stream + 1));
    r.set_stream(stream);
    r
}

/// A texture seed derived from the scene seed and a tag.
pub(crate) fn tex_seed(opts: &SceneOptions, tag: u32) -> u32 {
    let x = opts.seed.wrapping_mul(0x2545_f491_4f6c_dd1d) ^ (tag as u64).wrapping_mul(0x9e37_79b9);
    ((x >> 32) as u32) ^ (x as u32)
}

/// The pose of a camera at `center` looking at `target` with world `up` (COLMAP axes: x right,
/// y down, z forward): rows of `R_cam_from_world` are `right = f × up`, `down = f × right`, `f`.
pub fn look_at(center: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Rigid3 {
    let f = (target - center).normalize();
    let mut right = f.cross(up);
    if right.norm() < 1e-9 {
        // Looking straight along `up`: any perpendicular works.
        right = f.cross(&Vector3::x());
    }
    let right = right.normalize();
    let down = f.cross(&right);
    let r = Matrix3::from_rows(&[right.transpose(), down.transpose(), f.transpose()]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Rigid3::new(rotation, -(rotation * center))
}

/// A camera at `center` with heading `yaw` (radians, about z from +x) and `pitch` (up positive).
pub fn look_dir(center: &Vector3<f64>, yaw: f64, pitch: f64) -> Rigid3 {
    let f = Vector3::new(yaw.cos() * pitch.cos(), yaw.sin() * pitch.cos(), pitch.sin());
    look_at(center, &(center + f), &Vector3::z())
}

/// Collects primitives and materials.
#[derive(Default)]
pub(crate) struct Builder {
    pub primitives: Vec<Primitive>,
    pub materials: Vec<Material>,
}

impl Builder {
    pub fn material(&mut self, pattern: Pattern, color: Rgb, seed: u32) -> MaterialId {
        self.materials.push(Material { pattern, color, seed });
        (self.materials.len() - 1) as MaterialId
    }

    pub fn quad(
        &mut self,
        center: Vector3<f64>,
        u: Vector3<f64>,
        v: Vector3<f64>,
        half_u: f64,
        half_v: f64,
        m: MaterialId,
    ) {
        self.primitives.push(Primitive { shape: Shape::Quad(Quad { center, u, v, half_u, half_v }), material: m });
    }

    /// A wall rectangle from `a` to `b` (two floor points) between heights `z0` and `z1`,
    /// surface coordinates running from `a` (u) and from `z0` (v).
    pub fn wall(&mut self, a: Vector3<f64>, b: Vector3<f64>, z0: f64, z1: f64, m: MaterialId) {
        let along = b - a;
        let len = along.norm();
        let u = along / len;
        let center = (a + b) * 0.5 + Vector3::new(0.0, 0.0, 0.5 * (z0 + z1));
        self.quad(center, u, Vector3::z(), 0.5 * len, 0.5 * (z1 - z0), m);
    }

    /// An axis-aligned-in-yaw box: centre, yaw about z, half extents.
    pub fn boxed(&mut self, center: Vector3<f64>, yaw: f64, half: [f64; 3], m: MaterialId) {
        let (c, s) = (yaw.cos(), yaw.sin());
        let axes = [Vector3::new(c, s, 0.0), Vector3::new(-s, c, 0.0), Vector3::z()];
        self.primitives.push(Primitive { shape: Shape::Cuboid(Cuboid { center, axes, half }), material: m });
    }

    /// A vertical cylinder standing on `base`.
    pub fn cylinder(&mut self, base: Vector3<f64>, radius: f64, height: f64, m: MaterialId) {
        self.primitives.push(Primitive {
            shape: Shape::Cylinder(Cylinder { base, axis: Vector3::z(), ref_dir: Vector3::x(), radius, height }),
            material: m,
        });
        // A lid, so the cylinder looks solid from above.
        let center = base + Vector3::new(0.0, 0.0, height);
        self.primitives.push(Primitive {
            shape: Shape::Disk(Disk { center, u: Vector3::x(), v: Vector3::y(), radius }),
            material: m,
        });
    }

    pub fn sphere(&mut self, center: Vector3<f64>, radius: f64, m: MaterialId) {
        self.primitives.push(Primitive { shape: Shape::Sphere(Sphere { center, radius }), material: m });
    }

    /// Applies `x → R x + t` to the primitives from index `from` on, appending the copies.
    pub fn copy_transformed(&mut self, from: usize, to: usize, rotation: &UnitQuaternion<f64>, t: &Vector3<f64>) {
        for i in from..to {
            let p = self.primitives[i];
            let shape = match p.shape {
                Shape::Quad(q) => Shape::Quad(Quad {
                    center: rotation * q.center + t,
                    u: rotation * q.u,
                    v: rotation * q.v,
                    half_u: q.half_u,
                    half_v: q.half_v,
                }),
                Shape::Cuboid(b) => Shape::Cuboid(Cuboid {
                    center: rotation * b.center + t,
                    axes: [rotation * b.axes[0], rotation * b.axes[1], rotation * b.axes[2]],
                    half: b.half,
                }),
                Shape::Disk(k) => Shape::Disk(Disk {
                    center: rotation * k.center + t,
                    u: rotation * k.u,
                    v: rotation * k.v,
                    radius: k.radius,
                }),
                Shape::Cylinder(c) => Shape::Cylinder(Cylinder {
                    base: rotation * c.base + t,
                    axis: rotation * c.axis,
                    ref_dir: rotation * c.ref_dir,
                    ..c
                }),
                Shape::Sphere(s) => Shape::Sphere(Sphere { center: rotation * s.center + t, radius: s.radius }),
            };
            self.primitives.push(Primitive { shape, material: p.material });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_puts_the_target_on_the_optical_axis() {
        let c = Vector3::new(1.0, 2.0, 1.5);
        let t = Vector3::new(-3.0, 0.5, 0.2);
        let pose = look_at(&c, &t, &Vector3::z());
        let p = pose.transform_point(&t);
        assert!(p.x.abs() < 1e-12 && p.y.abs() < 1e-12 && p.z > 0.0);
        assert!((pose.center() - c).norm() < 1e-12);
        // World up maps to camera "up" (negative y).
        let up_cam = pose.rotation * Vector3::z();
        assert!(up_cam.y < 0.0);
        // Right-handed camera frame.
        let r = pose.rotation_matrix();
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }
}
