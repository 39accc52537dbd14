//! Synthetic scenes with exact ground truth for gluemap (issue #6).
//!
//! [`build_scene`] turns [`SceneOptions`] into a [`SynthScene`]: analytic geometry (quads,
//! boxes, discs, cylinders, spheres with procedural textures), a ground-truth COLMAP
//! [`Reconstruction`] (one shared camera, one image per pose, names `000000.png`, …) and the
//! scene's symmetries. Nothing is rendered until asked: [`SynthScene::cast_ray`] and
//! [`SynthScene::render_depth`] are exact ray casts, [`SynthScene::render_view`] makes the colour
//! images and [`writer::write_scene`] a scene folder (`images/`, `depth/`, `masks/`, `gt/`).
//!
//! The six kinds are the hard cases of the GLUEMAP paper (§1, §5): object-centric low
//! overlap (`turntable`), symmetry / Doppelgangers (`courtyard`), low texture (`room`), sparse
//! similar rooms (`apartment`), long trajectories (`street`), low parallax (`forward`).
//!
//! Pixel convention: COLMAP's (see `gluemap_core::scene::camera`): the centre of the top-left
//! pixel is (0.5, 0.5). All camera maths goes through core's `img_from_cam` / `cam_from_img`.

pub mod bvh;
pub mod consistency;
pub mod geometry;
pub mod npy;
pub mod options;
pub mod render;
pub mod scenes;
pub mod texture;
pub mod writer;

use nalgebra::{Matrix3, Vector2, Vector3};

use gluemap_core::scene::{Camera, CameraId, Image, ImageId, Reconstruction, Rigid3};

pub use geometry::{Hit, Primitive, Shape};
pub use options::{SceneKind, SceneOptions, ALL_SCENE_KINDS, SUPPORTED_CAMERA_MODELS};
pub use scenes::{look_at, Lighting};
pub use texture::{Material, Pattern};

/// The id of the single camera all images of a synthetic scene share.
pub const CAMERA_ID: CameraId = 1;

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("unknown scene kind '{0}' (expected one of turntable, courtyard, room, apartment, street, forward)")]
    UnknownKind(String),
    #[error("invalid option {option}: {problem}")]
    BadOption { option: &'static str, problem: String },
    #[error("image {0} is not in the scene")]
    UnknownImage(ImageId),
    #[error("output folder {path} is not empty (pass --overwrite to replace its scene files)")]
    OutputNotEmpty { path: std::path::PathBuf },
    #[error("{path}: {source}")]
    Io { path: std::path::PathBuf, source: std::io::Error },
    #[error("{path}: {problem}")]
    BadFile { path: std::path::PathBuf, problem: String },
    #[error("writing the ground-truth model to {path}: {message}")]
    Model { path: std::path::PathBuf, message: String },
}

/// The scene's surfaces: primitives, their materials and the acceleration structure.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    pub primitives: Vec<Primitive>,
    pub materials: Vec<Material>,
    bvh: bvh::Bvh,
}

impl Geometry {
    pub fn new(primitives: Vec<Primitive>, materials: Vec<Material>) -> Self {
        let bvh = bvh::Bvh::build(&primitives);
        Self { primitives, materials, bvh }
    }

    /// The nearest hit of `origin + t·dir`, `t > 0` (see [`geometry::T_MIN`]).
    #[inline]
    pub fn cast_ray(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<Hit> {
        self.bvh.cast(&self.primitives, origin, dir)
    }
}

/// A synthetic scene: ground truth, geometry, lighting.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthScene {
    /// The options it was built from (image size, camera model, noise, …).
    pub options: SceneOptions,
    /// GT camera (id [`CAMERA_ID`]) and images `1..=N` named `000000.png` … (no 3D points).
    pub reconstruction: Reconstruction,
    /// World-to-world rigid maps under which the scene's geometry looks (nearly) the same: the
    /// courtyard's 90°, 180°, 270° turns about its centre, the apartment's room-to-room shifts.
    /// Empty if none.
    pub symmetries: Vec<Rigid3>,
    pub geometry: Geometry,
    pub lighting: Lighting,
}

/// The name of the `index`-th image (0-based): `000000.png`, `000001.png`, …
pub fn image_name(index: usize) -> String {
    format!("{index:06}.png")
}

/// Builds a scene (geometry, trajectory, GT model). Cheap: renders nothing.
pub fn build_scene(opts: &SceneOptions) -> Result<SynthScene, SynthError> {
    opts.validate()?;
    let parts = scenes::build(opts);
    let mut reconstruction = Reconstruction::new();
    let camera = Camera {
        camera_id: CAMERA_ID,
        model: opts.camera_model,
        width: opts.width as u64,
        height: opts.height as u64,
        params: opts.camera_params(),
        has_prior_focal_length: true,
    };
    reconstruction.cameras.insert(CAMERA_ID, camera);
    for (i, pose) in parts.cams_from_world.into_iter().enumerate() {
        let image_id = (i + 1) as ImageId;
        let image =
            Image { image_id, name: image_name(i), camera_id: CAMERA_ID, frame_id: image_id, points2d: Vec::new() };
        reconstruction.add_image_with_trivial_frame(image, Some(pose));
    }
    Ok(SynthScene {
        options: opts.clone(),
        reconstruction,
        symmetries: parts.symmetries,
        geometry: Geometry::new(parts.primitives, parts.materials),
        lighting: parts.lighting,
    })
}

/// Where the rays of one view start and how camera directions turn into world directions.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ViewRays {
    pub center: Vector3<f64>,
    /// `R_world_from_cam`.
    pub world_from_cam: Matrix3<f64>,
}

impl SynthScene {
    /// The shared camera.
    pub fn camera(&self) -> &Camera {
        &self.reconstruction.cameras[&CAMERA_ID]
    }

    /// Image ids, ascending (`1..=N`).
    pub fn image_ids(&self) -> Vec<ImageId> {
        self.reconstruction.images.keys().copied().collect()
    }

    /// First hit of the ray `origin + t·dir` (world frame), `t > 0`. `dir` need not be unit;
    /// `t` is in units of `dir`.
    pub fn cast_ray(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<Hit> {
        self.geometry.cast_ray(origin, dir)
    }

    pub(crate) fn view_rays(&self, image_id: ImageId) -> Result<ViewRays, SynthError> {
        let pose = self.reconstruction.cam_from_world(image_id).ok_or(SynthError::UnknownImage(image_id))?;
        Ok(ViewRays { center: pose.center(), world_from_cam: pose.rotation_matrix().transpose() })
    }

    /// z-depth of image `image_id` on a `width × height` grid of the image: grid pixel `(c, r)`
    /// samples the image point `((c + 0.5)·W/width, (r + 0.5)·H/height)` in COLMAP pixels (`W×H`
    /// the camera's size), 0 where no surface (or where the camera's distortion cannot be
    /// inverted). Row-major.
    ///
    /// The ray of image point `p` is `d = R_world_from_cam · (x, y, 1)` with
    /// `(x, y) = cam_from_img(p)`; its hit parameter `t` is then exactly the z-depth.
    ///
    /// # Panics
    /// If `image_id` is not in the scene (see [`Self::try_render_depth`]).
    pub fn render_depth(&self, image_id: ImageId, width: u32, height: u32) -> Vec<f32> {
        match self.try_render_depth(image_id, width, height) {
            Ok(d) => d,
            Err(e) => panic!("render_depth: {e}"),
        }
    }

    /// [`Self::render_depth`] returning an error for an unknown image.
    pub fn try_render_depth(&self, image_id: ImageId, width: u32, height: u32) -> Result<Vec<f32>, SynthError> {
        use rayon::prelude::*;
        let view = self.view_rays(image_id)?;
        let camera = self.camera();
        let (sx, sy) = (camera.width as f64 / width as f64, camera.height as f64 / height as f64);
        let mut depth = vec![0f32; width as usize * height as usize];
        depth.par_chunks_mut(width as usize).enumerate().for_each(|(r, row)| {
            for (c, out) in row.iter_mut().enumerate() {
                let xy = Vector2::new((c as f64 + 0.5) * sx, (r as f64 + 0.5) * sy);
                let Ok(n) = camera.cam_from_img(&xy) else { continue };
                let dir = view.world_from_cam * Vector3::new(n.x, n.y, 1.0);
                if let Some(hit) = self.geometry.cast_ray(&view.center, &dir) {
                    *out = hit.t as f32;
                }
            }
        });
        Ok(depth)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_builds_with_the_requested_images() {
        for kind in ALL_SCENE_KINDS {
            let opts = SceneOptions { num_images: 7, ..SceneOptions::new(kind) };
            let s = build_scene(&opts).unwrap();
            assert_eq!(s.reconstruction.images.len(), 7);
            assert_eq!(s.reconstruction.images[&1].name, "000000.png");
            assert!(s.reconstruction.check_consistency().is_ok());
            assert!(!s.geometry.primitives.is_empty());
        }
    }

    #[test]
    fn every_view_sees_surfaces() {
        for kind in ALL_SCENE_KINDS {
            let s =
                build_scene(&SceneOptions { num_images: 6, width: 64, height: 48, ..SceneOptions::new(kind) }).unwrap();
            for id in s.image_ids() {
                let d = s.render_depth(id, 32, 24);
                let hit = d.iter().filter(|&&z| z > 0.0).count();
                assert!(hit * 2 > d.len(), "{kind} image {id}: only {hit} of {} pixels see a surface", d.len());
            }
        }
    }

    #[test]
    fn courtyard_is_invariant_under_its_symmetries() {
        let s = build_scene(&SceneOptions { num_images: 4, ..SceneOptions::new(SceneKind::Courtyard) }).unwrap();
        assert_eq!(s.symmetries.len(), 3);
        let o = Vector3::new(1.0, -2.0, 1.6);
        for k in 0..50 {
            let a = k as f64 * 0.37;
            let d = Vector3::new(a.cos(), a.sin(), 0.2 * (k as f64 * 0.7).sin());
            let h = s.cast_ray(&o, &d).unwrap();
            for sym in &s.symmetries {
                let h2 = s.cast_ray(&sym.transform_point(&o), &(sym.rotation * d)).unwrap();
                assert!((h.t - h2.t).abs() < 1e-9 * h.t.max(1.0));
                assert!((h.uv[0] - h2.uv[0]).abs() < 1e-6 && (h.uv[1] - h2.uv[1]).abs() < 1e-6);
                assert_eq!(h.material, h2.material);
            }
        }
    }

    #[test]
    fn unknown_image_is_an_error() {
        let s = build_scene(&SceneOptions { num_images: 2, ..SceneOptions::new(SceneKind::Room) }).unwrap();
        assert!(matches!(s.try_render_depth(99, 8, 8), Err(SynthError::UnknownImage(99))));
    }
}
