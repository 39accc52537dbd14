//! Analytic primitives and their ray intersections: rectangles (quads), boxes (six quads),
//! finite cylinders and spheres.
//!
//! Every intersection solves `o + t·d ∈ surface` in closed form for the ray origin `o` and
//! direction `d` (not necessarily unit: `t` is measured in units of `d`, so a camera ray
//! `d = R_world_from_cam · (x, y, 1)` gives `t` = the z-depth along the camera axis directly).
//! Only hits with `t > T_MIN` count, so a ray leaving a surface does not hit it again.
//!
//! Besides `t`, a hit carries the geometric normal (facing the ray) and 2D surface
//! coordinates `uv` in model units (metres on quads and cylinders, radians × radius on
//! spheres), which the textures use so that patterns have a fixed physical size.

use nalgebra::Vector3;

/// Smallest accepted ray parameter (relative to `|d|`): self-intersection guard.
pub const T_MIN: f64 = 1e-9;

/// Index of a primitive in [`crate::SynthScene::geometry`].
pub type PrimitiveId = u32;
/// Index of a material in the scene's material table.
pub type MaterialId = u32;

/// A ray–surface intersection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Ray parameter: the hit point is `origin + t·dir`.
    pub t: f64,
    /// The hit point in world coordinates.
    pub point: Vector3<f64>,
    /// Unit geometric normal, oriented against the ray (`normal · dir ≤ 0`).
    pub normal: Vector3<f64>,
    /// Surface coordinates in model units (see the module docs).
    pub uv: [f64; 2],
    pub primitive: PrimitiveId,
    pub material: MaterialId,
}

/// A rectangle `c + a·u + b·v`, `|a| ≤ half_u`, `|b| ≤ half_v` (u, v orthonormal).
/// Surface coordinates are `(a + half_u, b + half_v)`: the lower-left corner is `(0, 0)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quad {
    pub center: Vector3<f64>,
    pub u: Vector3<f64>,
    pub v: Vector3<f64>,
    pub half_u: f64,
    pub half_v: f64,
}

/// A box: centre, orthonormal right-handed `axes`, half extents along them. Surface coordinates
/// on the face normal to axis k are the in-face coordinates along axes k+1 and k+2 (mod 3),
/// measured from the face's corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cuboid {
    pub center: Vector3<f64>,
    pub axes: [Vector3<f64>; 3],
    pub half: [f64; 3],
}

/// A finite open cylinder (lateral surface only): axis from `base` along unit `axis` for
/// `height`, radius `radius`. `ref_dir` (unit, ⟂ axis) fixes angle 0 of the surface coordinates
/// `(radius · angle, height along the axis)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cylinder {
    pub base: Vector3<f64>,
    pub axis: Vector3<f64>,
    pub ref_dir: Vector3<f64>,
    pub radius: f64,
    pub height: f64,
}

/// A flat disc `c + a·u + b·v`, `a² + b² ≤ radius²`; surface coordinates `(a + r, b + r)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disk {
    pub center: Vector3<f64>,
    pub u: Vector3<f64>,
    pub v: Vector3<f64>,
    pub radius: f64,
}

/// A sphere; surface coordinates are `(radius · longitude, radius · latitude)` about world z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    pub center: Vector3<f64>,
    pub radius: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Quad(Quad),
    Cuboid(Cuboid),
    Disk(Disk),
    Cylinder(Cylinder),
    Sphere(Sphere),
}

/// A shape with its material.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    pub shape: Shape,
    pub material: MaterialId,
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Aabb {
    pub fn empty() -> Self {
        Self { min: Vector3::repeat(f64::INFINITY), max: Vector3::repeat(f64::NEG_INFINITY) }
    }

    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb { min: self.min.inf(&o.min), max: self.max.sup(&o.max) }
    }

    pub fn centroid(&self) -> Vector3<f64> {
        (self.min + self.max) * 0.5
    }

    /// Slab test: the entry parameter of the ray `o + t·d` (with `inv_d = 1/d` per axis) if it
    /// meets the box within `(T_MIN, t_max)`.
    #[inline]
    pub fn ray_entry(&self, o: &Vector3<f64>, inv_d: &Vector3<f64>, t_max: f64) -> Option<f64> {
        let mut t0 = T_MIN;
        let mut t1 = t_max;
        for k in 0..3 {
            let a = (self.min[k] - o[k]) * inv_d[k];
            let b = (self.max[k] - o[k]) * inv_d[k];
            // NaN (0·∞ on a slab boundary) must not shrink the interval: max/min ignore NaN.
            let (near, far) = if a <= b { (a, b) } else { (b, a) };
            t0 = t0.max(near);
            t1 = t1.min(far);
        }
        (t0 <= t1).then_some(t0)
    }
}

/// The six faces of a box with centre `c`, orthonormal axes `axes` (columns) and half extents
/// `half`, as outward-facing quads.
pub fn box_faces(c: &Vector3<f64>, axes: &[Vector3<f64>; 3], half: &[f64; 3]) -> [Quad; 6] {
    let mut faces = [Quad { center: *c, u: axes[0], v: axes[1], half_u: 0.0, half_v: 0.0 }; 6];
    let mut n = 0;
    for k in 0..3 {
        let (i, j) = ((k + 1) % 3, (k + 2) % 3);
        for sign in [1.0, -1.0] {
            // u × v = sign · axes[k] (right-handed axes): outward normal.
            let (u, v, hu, hv) =
                if sign > 0.0 { (axes[i], axes[j], half[i], half[j]) } else { (axes[j], axes[i], half[j], half[i]) };
            faces[n] = Quad { center: c + axes[k] * (sign * half[k]), u, v, half_u: hu, half_v: hv };
            n += 1;
        }
    }
    faces
}

impl Shape {
    /// Conservative bounding box.
    pub fn aabb(&self) -> Aabb {
        match self {
            Shape::Quad(q) => {
                let e = q.u.abs() * q.half_u + q.v.abs() * q.half_v;
                // A tiny pad so that axis-aligned (zero-thickness) quads still have a box.
                let pad = Vector3::repeat(1e-9 * (1.0 + q.center.amax()));
                Aabb { min: q.center - e - pad, max: q.center + e + pad }
            }
            Shape::Cuboid(b) => {
                let e = b.axes[0].abs() * b.half[0] + b.axes[1].abs() * b.half[1] + b.axes[2].abs() * b.half[2];
                Aabb { min: b.center - e, max: b.center + e }
            }
            Shape::Disk(k) => {
                let n = k.u.cross(&k.v);
                let e = Vector3::from_fn(|i, _| k.radius * (1.0 - n[i] * n[i]).max(0.0).sqrt());
                let pad = Vector3::repeat(1e-9 * (1.0 + k.center.amax()));
                Aabb { min: k.center - e - pad, max: k.center + e + pad }
            }
            Shape::Cylinder(c) => {
                let top = c.base + c.axis * c.height;
                // Disc extent along world axis k: r·√(1 − a_k²).
                let e = Vector3::from_fn(|k, _| c.radius * (1.0 - c.axis[k] * c.axis[k]).max(0.0).sqrt());
                Aabb { min: c.base.inf(&top) - e, max: c.base.sup(&top) + e }
            }
            Shape::Sphere(s) => {
                Aabb { min: s.center - Vector3::repeat(s.radius), max: s.center + Vector3::repeat(s.radius) }
            }
        }
    }

    /// The nearest intersection with `t ∈ (T_MIN, t_max)`: `(t, normal facing the ray, uv)`.
    #[inline]
    pub fn intersect(&self, o: &Vector3<f64>, d: &Vector3<f64>, t_max: f64) -> Option<(f64, Vector3<f64>, [f64; 2])> {
        match self {
            Shape::Quad(q) => intersect_quad(q, o, d, t_max),
            Shape::Cuboid(b) => intersect_cuboid(b, o, d, t_max),
            Shape::Disk(k) => intersect_disk(k, o, d, t_max),
            Shape::Cylinder(c) => intersect_cylinder(c, o, d, t_max),
            Shape::Sphere(s) => intersect_sphere(s, o, d, t_max),
        }
    }
}

/// Plane `n·(x − c) = 0` with `n = u × v` through `center`, spanned by the unit axes `u`, `v`:
/// `t = n·(c − o) / n·d`, the in-plane coordinates `a = u·(x − c)`, `b = v·(x − c)` of the hit,
/// and the normal facing the ray. The shared first step of [`intersect_quad`] and [`intersect_disk`].
#[inline]
fn intersect_plane(
    center: &Vector3<f64>,
    u: &Vector3<f64>,
    v: &Vector3<f64>,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    t_max: f64,
) -> Option<(f64, Vector3<f64>, f64, f64)> {
    let n = u.cross(v);
    let denom = n.dot(d);
    if denom.abs() < 1e-300 {
        return None;
    }
    let t = n.dot(&(center - o)) / denom;
    if !(t > T_MIN && t < t_max) {
        return None;
    }
    let rel = o + d * t - center;
    let normal = if denom < 0.0 { n } else { -n };
    Some((t, normal, u.dot(&rel), v.dot(&rel)))
}

/// The quad's plane ([`intersect_plane`]), then `|a| ≤ half_u`, `|b| ≤ half_v`.
#[inline]
fn intersect_quad(q: &Quad, o: &Vector3<f64>, d: &Vector3<f64>, t_max: f64) -> Option<(f64, Vector3<f64>, [f64; 2])> {
    let (t, normal, a, b) = intersect_plane(&q.center, &q.u, &q.v, o, d, t_max)?;
    if a.abs() > q.half_u || b.abs() > q.half_v {
        return None;
    }
    Some((t, normal, [a + q.half_u, b + q.half_v]))
}

/// Slabs in the box's frame (Kay & Kajiya 1986): with `o' = Aᵀ(o − c)`, `d' = Aᵀ d`, each axis
/// gives the interval `((±h_k − o'_k) / d'_k)`; the ray is inside the box on their intersection
/// `[t_near, t_far]`. The hit is `t_near` (entering, on the face of the axis that set it), or
/// `t_far` when the origin is inside.
#[inline]
fn intersect_cuboid(
    b: &Cuboid,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    t_max: f64,
) -> Option<(f64, Vector3<f64>, [f64; 2])> {
    let w = o - b.center;
    let (mut t_near, mut t_far) = (f64::NEG_INFINITY, f64::INFINITY);
    let (mut k_near, mut k_far) = (0usize, 0usize);
    let mut ol = [0.0; 3];
    let mut dl = [0.0; 3];
    for k in 0..3 {
        ol[k] = b.axes[k].dot(&w);
        dl[k] = b.axes[k].dot(d);
        if dl[k].abs() < 1e-300 {
            if ol[k].abs() > b.half[k] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / dl[k];
        let (mut t0, mut t1) = ((-b.half[k] - ol[k]) * inv, (b.half[k] - ol[k]) * inv);
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
        }
        if t0 > t_near {
            t_near = t0;
            k_near = k;
        }
        if t1 < t_far {
            t_far = t1;
            k_far = k;
        }
    }
    if t_near > t_far {
        return None;
    }
    let (t, k) = if t_near > T_MIN {
        (t_near, k_near)
    } else if t_far > T_MIN {
        (t_far, k_far)
    } else {
        return None;
    };
    if t >= t_max {
        return None;
    }
    let normal = if dl[k] > 0.0 { -b.axes[k] } else { b.axes[k] };
    let (i, j) = ((k + 1) % 3, (k + 2) % 3);
    let uv = [ol[i] + dl[i] * t + b.half[i], ol[j] + dl[j] * t + b.half[j]];
    Some((t, normal, uv))
}

/// The disc's plane ([`intersect_plane`]), then `a² + b² ≤ r²`.
#[inline]
fn intersect_disk(k: &Disk, o: &Vector3<f64>, d: &Vector3<f64>, t_max: f64) -> Option<(f64, Vector3<f64>, [f64; 2])> {
    let (t, normal, a, b) = intersect_plane(&k.center, &k.u, &k.v, o, d, t_max)?;
    if a * a + b * b > k.radius * k.radius {
        return None;
    }
    Some((t, normal, [a + k.radius, b + k.radius]))
}

/// Infinite cylinder `|(x − b) − ((x − b)·a) a|² = r²` is the quadratic
/// `A t² + 2B t + C = 0` in the components of `o − b` and `d` perpendicular to the axis; of its
/// two roots the nearest one whose axial coordinate lies in `[0, height]` counts (so the inside of
/// an open cylinder is visible through its ends).
#[inline]
fn intersect_cylinder(
    c: &Cylinder,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    t_max: f64,
) -> Option<(f64, Vector3<f64>, [f64; 2])> {
    let w = o - c.base;
    let d_perp = d - c.axis * c.axis.dot(d);
    let w_perp = w - c.axis * c.axis.dot(&w);
    let a = d_perp.norm_squared();
    if a < 1e-300 {
        return None;
    }
    let b = d_perp.dot(&w_perp);
    let cc = w_perp.norm_squared() - c.radius * c.radius;
    let disc = b * b - a * cc;
    if disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    // Numerically stable roots: q = −(b + sign(b)·√disc), t = q/a and c/q.
    let qv = if b >= 0.0 { -(b + sq) } else { -b + sq };
    let (mut t0, mut t1) = (qv / a, if qv != 0.0 { cc / qv } else { qv / a });
    if t0 > t1 {
        std::mem::swap(&mut t0, &mut t1);
    }
    for t in [t0, t1] {
        if !(t > T_MIN && t < t_max) {
            continue;
        }
        let p = w + d * t;
        let h = c.axis.dot(&p);
        if h < 0.0 || h > c.height {
            continue;
        }
        let radial = p - c.axis * h;
        let mut normal = radial / c.radius;
        if normal.dot(d) > 0.0 {
            normal = -normal;
        }
        let side = c.axis.cross(&c.ref_dir);
        let angle = radial.dot(&side).atan2(radial.dot(&c.ref_dir));
        return Some((t, normal.normalize(), [c.radius * (angle + std::f64::consts::PI), h]));
    }
    None
}

/// `|o + t·d − c|² = r²`, the same stable quadratic as the cylinder.
#[inline]
fn intersect_sphere(
    s: &Sphere,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    t_max: f64,
) -> Option<(f64, Vector3<f64>, [f64; 2])> {
    let w = o - s.center;
    let a = d.norm_squared();
    let b = w.dot(d);
    let cc = w.norm_squared() - s.radius * s.radius;
    let disc = b * b - a * cc;
    if disc < 0.0 || a < 1e-300 {
        return None;
    }
    let sq = disc.sqrt();
    let qv = if b >= 0.0 { -(b + sq) } else { -b + sq };
    let (mut t0, mut t1) = (qv / a, if qv != 0.0 { cc / qv } else { qv / a });
    if t0 > t1 {
        std::mem::swap(&mut t0, &mut t1);
    }
    let t = if t0 > T_MIN && t0 < t_max {
        t0
    } else if t1 > T_MIN && t1 < t_max {
        t1
    } else {
        return None;
    };
    let p = w + d * t;
    let mut normal = p / s.radius;
    if normal.dot(d) > 0.0 {
        normal = -normal;
    }
    let lon = p.y.atan2(p.x);
    let lat = (p.z / s.radius).clamp(-1.0, 1.0).asin();
    Some((
        t,
        normal.normalize(),
        [s.radius * (lon + std::f64::consts::PI), s.radius * (lat + std::f64::consts::FRAC_PI_2)],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quad_hit_has_uv_and_facing_normal() {
        let q =
            Quad { center: Vector3::new(0.0, 0.0, 5.0), u: Vector3::x(), v: Vector3::y(), half_u: 1.0, half_v: 2.0 };
        let (t, n, uv) =
            Shape::Quad(q).intersect(&Vector3::new(0.5, -1.0, 0.0), &Vector3::new(0.0, 0.0, 2.0), 1e9).unwrap();
        assert!((t - 2.5).abs() < 1e-12);
        assert!((n - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        assert!((uv[0] - 1.5).abs() < 1e-12 && (uv[1] - 1.0).abs() < 1e-12);
        assert!(Shape::Quad(q).intersect(&Vector3::new(1.5, 0.0, 0.0), &Vector3::z(), 1e9).is_none());
        assert!(Shape::Quad(q).intersect(&Vector3::new(0.0, 0.0, 0.0), &Vector3::z(), 4.0).is_none());
    }

    #[test]
    fn cuboid_matches_its_six_faces() {
        let axes = [Vector3::new(0.6, 0.8, 0.0), Vector3::new(-0.8, 0.6, 0.0), Vector3::z()];
        let (c, half) = (Vector3::new(1.0, -2.0, 0.5), [0.7, 0.3, 1.1]);
        let cub = Shape::Cuboid(Cuboid { center: c, axes, half });
        let faces = box_faces(&c, &axes, &half);
        for k in 0..500 {
            let a = k as f64 * 0.61;
            let o = Vector3::new(4.0 * a.cos(), 4.0 * a.sin(), (k as f64 * 0.37).sin() * 3.0);
            let d = c + Vector3::new((a * 3.1).sin(), (a * 1.7).cos(), (a * 2.3).sin()) * 0.9 - o;
            let want = faces
                .iter()
                .filter_map(|q| Shape::Quad(*q).intersect(&o, &d, f64::INFINITY))
                .map(|h| h.0)
                .reduce(f64::min);
            let got = cub.intersect(&o, &d, f64::INFINITY).map(|h| h.0);
            match (want, got) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 1e-12, "{a} vs {b}"),
                (None, None) => {}
                other => panic!("ray {k}: faces {:?}, cuboid {:?}", other.0, other.1),
            }
        }
        // From inside: the exit face.
        let (t, n, _) = cub.intersect(&c, &axes[2], f64::INFINITY).unwrap();
        assert!((t - 1.1).abs() < 1e-12 && (n + axes[2]).norm() < 1e-12);
    }

    #[test]
    fn box_faces_point_outward() {
        let c = Vector3::new(1.0, 2.0, 3.0);
        let faces = box_faces(&c, &[Vector3::x(), Vector3::y(), Vector3::z()], &[1.0, 2.0, 3.0]);
        for f in &faces {
            let n = f.u.cross(&f.v);
            assert!(n.dot(&(f.center - c)) > 0.0);
        }
    }

    #[test]
    fn sphere_and_cylinder_hits_lie_on_surface() {
        let s = Sphere { center: Vector3::new(0.0, 0.0, 10.0), radius: 2.0 };
        let (t, _, _) = Shape::Sphere(s).intersect(&Vector3::zeros(), &Vector3::z(), 1e9).unwrap();
        assert!((t - 8.0).abs() < 1e-12);
        let c = Cylinder {
            base: Vector3::new(0.0, 5.0, -1.0),
            axis: Vector3::z(),
            ref_dir: Vector3::x(),
            radius: 1.0,
            height: 2.0,
        };
        let (t, n, _) = Shape::Cylinder(c).intersect(&Vector3::zeros(), &Vector3::y(), 1e9).unwrap();
        assert!((t - 4.0).abs() < 1e-12);
        assert!((n - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        // Above the cylinder's top: a miss.
        assert!(Shape::Cylinder(c).intersect(&Vector3::new(0.0, 0.0, 1.5), &Vector3::y(), 1e9).is_none());
    }
}
