//! Rigid and similarity transforms.
//!
//! Naming follows COLMAP: `b_from_a` maps coordinates in frame `a` to frame `b`,
//! so `cam_from_world * x_world = x_cam` and `(c_from_b * b_from_a) = c_from_a`.
//! Quaternions are stored exactly as read (COLMAP files hold `w, x, y, z`);
//! nothing here renormalizes silently, so values round-trip bit for bit.

use nalgebra::{Matrix3, Matrix3x4, Quaternion, UnitQuaternion, Vector3};

/// A rigid transform `x_b = R x_a + t` (rotation as a unit quaternion).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid3 {
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
}

impl Default for Rigid3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Rigid3 {
    pub fn identity() -> Self {
        Self { rotation: UnitQuaternion::identity(), translation: Vector3::zeros() }
    }

    pub fn new(rotation: UnitQuaternion<f64>, translation: Vector3<f64>) -> Self {
        Self { rotation, translation }
    }

    /// From COLMAP's on-disk layout `qw qx qy qz tx ty tz`, keeping the quaternion's
    /// values exactly (no renormalization), as COLMAP does when it reads a model.
    pub fn from_colmap(q_wxyz: [f64; 4], t: [f64; 3]) -> Self {
        Self {
            rotation: UnitQuaternion::new_unchecked(Quaternion::new(q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3])),
            translation: Vector3::new(t[0], t[1], t[2]),
        }
    }

    /// COLMAP's on-disk quaternion order `w, x, y, z`.
    pub fn quat_wxyz(&self) -> [f64; 4] {
        let q = self.rotation.quaternion();
        [q.w, q.i, q.j, q.k]
    }

    pub fn translation_array(&self) -> [f64; 3] {
        [self.translation.x, self.translation.y, self.translation.z]
    }

    pub fn from_matrix(rotation: &Matrix3<f64>, translation: Vector3<f64>) -> Self {
        let rot = nalgebra::Rotation3::from_matrix_unchecked(*rotation);
        Self { rotation: UnitQuaternion::from_rotation_matrix(&rot), translation }
    }

    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.rotation.to_rotation_matrix().into_inner()
    }

    /// The 3×4 matrix `[R | t]`.
    pub fn matrix3x4(&self) -> Matrix3x4<f64> {
        let r = self.rotation_matrix();
        let mut m = Matrix3x4::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    pub fn transform_point(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * x + self.translation
    }

    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        Self { rotation: r_inv, translation: -(r_inv * self.translation) }
    }

    /// For a `cam_from_world` transform: the camera centre in world coordinates, `c = -Rᵀ t`.
    pub fn center(&self) -> Vector3<f64> {
        -(self.rotation.inverse() * self.translation)
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.quat_wxyz().iter().chain(self.translation_array().iter()).all(|v| v.is_finite())
    }
}

impl std::ops::Mul for Rigid3 {
    type Output = Rigid3;
    /// `(c_from_b * b_from_a) = c_from_a`.
    fn mul(self, rhs: Rigid3) -> Rigid3 {
        Rigid3 {
            rotation: self.rotation * rhs.rotation,
            translation: self.rotation * rhs.translation + self.translation,
        }
    }
}

/// A similarity transform `x_b = s R x_a + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sim3 {
    pub scale: f64,
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
}

impl Default for Sim3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Sim3 {
    pub fn identity() -> Self {
        Self { scale: 1.0, rotation: UnitQuaternion::identity(), translation: Vector3::zeros() }
    }

    pub fn transform_point(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * x * self.scale + self.translation
    }

    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        let s_inv = 1.0 / self.scale;
        Self { scale: s_inv, rotation: r_inv, translation: -(r_inv * self.translation) * s_inv }
    }

    /// Maps a `cam_from_a` pose into `cam_from_b` where `self = b_from_a`:
    /// `cam_from_b = cam_from_a * a_from_b`, with the translation rescaled so the
    /// result stays rigid (COLMAP's `TransformPose`).
    pub fn transform_cam_from_world(&self, cam_from_a: &Rigid3) -> Rigid3 {
        let a_from_b = self.inverse();
        let rotation = cam_from_a.rotation * a_from_b.rotation;
        let translation =
            (cam_from_a.rotation * a_from_b.translation) * self.scale + cam_from_a.translation * self.scale;
        Rigid3 { rotation, translation }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_inverse_is_identity() {
        let a = Rigid3::new(UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1), Vector3::new(1.0, -2.0, 0.5));
        let id = a * a.inverse();
        assert!(id.rotation.angle() < 1e-12);
        assert!(id.translation.norm() < 1e-12);
    }

    #[test]
    fn center_is_fixed_point_of_inverse() {
        let a = Rigid3::new(UnitQuaternion::from_euler_angles(0.1, 0.7, -0.4), Vector3::new(3.0, 1.0, -2.0));
        let c = a.center();
        assert!(a.transform_point(&c).norm() < 1e-12);
    }

    #[test]
    fn colmap_layout_roundtrips_exactly() {
        let q = [0.5718831882072738, -0.63119972868808227, 0.39096150051251827, 0.34883466953124886];
        let t = [-3.4804670387709393, -1.1964832309340001, -9.8448352068120002];
        let p = Rigid3::from_colmap(q, t);
        assert_eq!(p.quat_wxyz(), q);
        assert_eq!(p.translation_array(), t);
    }

    #[test]
    fn sim3_maps_camera_consistently() {
        let s = Sim3 {
            scale: 2.5,
            rotation: UnitQuaternion::from_euler_angles(0.2, 0.1, -0.3),
            translation: Vector3::new(1.0, 2.0, 3.0),
        };
        let cam = Rigid3::new(UnitQuaternion::from_euler_angles(-0.5, 0.4, 0.2), Vector3::new(0.3, -0.1, 4.0));
        let x_a = Vector3::new(0.7, -1.2, 2.2);
        let x_b = s.transform_point(&x_a);
        let cam_b = s.transform_cam_from_world(&cam);
        // The point seen from the camera is the same up to the scale.
        let in_a = cam.transform_point(&x_a) * s.scale;
        let in_b = cam_b.transform_point(&x_b);
        assert!((in_a - in_b).norm() < 1e-12, "{in_a} vs {in_b}");
        let inv = s.inverse();
        assert!((inv.transform_point(&x_b) - x_a).norm() < 1e-12);
    }
}
