//! Pose composition bit-for-bit as COLMAP (Eigen, SSE2 build of pycolmap 4.2.1) computes it.
//!
//! COLMAP writes an image's `cam_from_world` into images.bin/.txt. For the reference sensor
//! of a rig it is the frame's `rig_from_world` as stored; for any other sensor it is
//! `sensor_from_rig * rig_from_world` (COLMAP `Frame::SensorFromWorld`, `Rigid3d operator*`):
//!
//! ```text
//! q_c = normalize(q_a ⊗ q_b)          (Eigen quat_product, SSE2 kernel)
//! t_c = t_a + q_a · t_b               (Eigen _transformVector)
//! ```
//!
//! The order of floating-point operations below is the one Eigen's SSE2 kernels use
//! (`Geometry_SIMD.h` `quat_product`, packet `squaredNorm` of the 4 coefficients stored as
//! `x y z w`), so the result is identical to the last bit; nalgebra's operators round
//! differently. Verified against pycolmap's `Rigid3d.__mul__` on 20 000 random pairs.

use gluemap_core::scene::{Frame, ImageId, Reconstruction, Rig, Rigid3, SensorId};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// `c_from_a = c_from_b * b_from_a`, rounded exactly as COLMAP's `Rigid3d operator*`.
pub fn compose_colmap(c_from_b: &Rigid3, b_from_a: &Rigid3) -> Rigid3 {
    let a = c_from_b.rotation.quaternion();
    let b = b_from_a.rotation.quaternion();
    let (ax, ay, az, aw) = (a.i, a.j, a.k, a.w);
    let (bx, by, bz, bw) = (b.i, b.j, b.k, b.w);
    // Eigen quat_product<SSE, double>: t1 = ww*xy + yy*zw, t2 = zz*xy - xx*zw,
    // xy = t1 -/+ swap(t2); then the same for zw.
    let x = (aw * bx + ay * bz) - (az * by - ax * bw);
    let y = (aw * by + ay * bw) + (az * bx - ax * bz);
    let z = (aw * bz - ay * bx) + (az * bw + ax * by);
    let w = (aw * bw - ay * by) - (az * bz + ax * bx);
    // Eigen normalized(): coefficients / sqrt(squaredNorm), squaredNorm summed as two packets.
    let n2 = (x * x + z * z) + (y * y + w * w);
    let (x, y, z, w) = if n2 > 0.0 {
        let s = n2.sqrt();
        (x / s, y / s, z / s, w / s)
    } else {
        (x, y, z, w)
    };
    let rotation = UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z));
    let rb = rotate_colmap(&c_from_b.rotation, &b_from_a.translation);
    let translation =
        Vector3::new(c_from_b.translation.x + rb.x, c_from_b.translation.y + rb.y, c_from_b.translation.z + rb.z);
    Rigid3 { rotation, translation }
}

/// `q · v` as Eigen's `QuaternionBase::_transformVector`: `uv = 2 (u × v)`, `v + w uv + u × uv`.
pub fn rotate_colmap(q: &UnitQuaternion<f64>, v: &Vector3<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    let u = [q.i, q.j, q.k];
    let v = [v.x, v.y, v.z];
    let cross =
        |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let mut uv = cross(u, v);
    for c in &mut uv {
        *c += *c;
    }
    let c2 = cross(u, uv);
    Vector3::new((v[0] + q.w * uv[0]) + c2[0], (v[1] + q.w * uv[1]) + c2[1], (v[2] + q.w * uv[2]) + c2[2])
}

/// COLMAP's `Frame::SensorFromWorld` for a camera: the frame pose itself for the rig's
/// reference sensor, else `sensor_from_rig * rig_from_world`. None when the frame has no
/// pose or the sensor's pose in the rig is unknown.
pub fn sensor_from_world_colmap(rig: &Rig, frame: &Frame, sensor: SensorId) -> Option<Rigid3> {
    let rig_from_world = frame.rig_from_world?;
    if rig.ref_sensor_id == sensor {
        return Some(rig_from_world);
    }
    let sensor_from_rig = rig.non_ref_sensors.iter().find(|(s, _)| *s == sensor).and_then(|(_, p)| *p)?;
    Some(compose_colmap(&sensor_from_rig, &rig_from_world))
}

/// An image's `cam_from_world` exactly as COLMAP computes (and writes) it; None if the image,
/// its frame or rig is missing, the frame has no pose, or the sensor pose is unknown.
/// (`Reconstruction::cam_from_world` gives the same pose up to rounding.)
pub fn colmap_cam_from_world(rec: &Reconstruction, image_id: ImageId) -> Option<Rigid3> {
    let im = rec.images.get(&image_id)?;
    let frame = rec.frames.get(&im.frame_id)?;
    let rig = rec.rigs.get(&frame.rig_id)?;
    sensor_from_world_colmap(rig, frame, SensorId::camera(im.camera_id))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig(q: [f64; 4], t: [f64; 3]) -> Rigid3 {
        Rigid3::from_colmap(q, t)
    }

    #[test]
    fn compose_matches_pycolmap_bits() {
        // Reference: pycolmap 4.2.1, Rigid3d(Rotation3d(q1 / |q1|), [1, 2, 3])
        //   * Rigid3d(Rotation3d([-0.5, 0.5, 0.5, 0.5]), [-1, 0.5, 2]), q1 = [0.1, 0.2, 0.3, 0.9] (xyzw).
        let f = f64::from_bits;
        let a = rig(
            [f(0x3fed8c554c37f5ac), f(0x3fba43da0adc6899), f(0x3fca43da0adc6899), f(0x3fd3b2e388254e72)],
            [1.0, 2.0, 3.0],
        );
        let b = rig([0.5, -0.5, 0.5, 0.5], [-1.0, 0.5, 2.0]);
        let c = compose_colmap(&a, &b);
        let want_q = [0x3fd06a6846c9c160u64, 0xbfdd8c554c37f5ac, 0x3fd6fb5ec980db86, 0x3fe89f9c6a2ea20f];
        let want_t = [0x3feca1af286bca1au64, 0x3ffa86bca1af286c, 0x40150d79435e50d8];
        assert_eq!(c.quat_wxyz().map(f64::to_bits), want_q);
        assert_eq!(c.translation_array().map(f64::to_bits), want_t);
        // Agrees with nalgebra's composition up to rounding.
        let e = a * b;
        assert!((e.translation - c.translation).norm() < 1e-12);
        assert!(e.rotation.angle_to(&c.rotation) < 1e-7);
    }

    #[test]
    fn reference_sensor_keeps_frame_pose() {
        let pose = rig([0.5, 0.5, 0.5, 0.6], [1.0, 2.0, 3.0]); // deliberately not unit
        let mut r = Rig::trivial(1, 1);
        r.non_ref_sensors.push((SensorId::camera(2), Some(rig([1.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.0]))));
        r.non_ref_sensors.push((SensorId::camera(3), None));
        let frame = Frame { frame_id: 1, rig_id: 1, rig_from_world: Some(pose), data_ids: vec![] };
        assert_eq!(sensor_from_world_colmap(&r, &frame, SensorId::camera(1)), Some(pose));
        let p2 = sensor_from_world_colmap(&r, &frame, SensorId::camera(2)).unwrap();
        let n: f64 = p2.quat_wxyz().iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-15, "composition normalizes");
        assert_eq!(sensor_from_world_colmap(&r, &frame, SensorId::camera(3)), None);
        assert_eq!(sensor_from_world_colmap(&r, &frame, SensorId::camera(9)), None);
    }
}
