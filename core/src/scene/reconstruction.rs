//! A reconstruction: cameras, rigs, frames, images and 3D points, keyed by COLMAP ids.
//!
//! Ordered maps keep iteration (and therefore every file we write) deterministic.

use std::collections::{BTreeMap, HashMap};

use super::camera::{Camera, CameraId};
use super::image::{Image, ImageId};
use super::point3d::{Point3D, Point3DId};
use super::rig::{DataId, Frame, FrameId, Rig, RigId, SensorId, SensorType};
use super::rigid3::Rigid3;

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reconstruction {
    pub cameras: BTreeMap<CameraId, Camera>,
    pub rigs: BTreeMap<RigId, Rig>,
    pub frames: BTreeMap<FrameId, Frame>,
    pub images: BTreeMap<ImageId, Image>,
    pub points3d: BTreeMap<Point3DId, Point3D>,
}

/// Why a reconstruction is not internally consistent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConsistencyError {
    #[error("image {image_id} refers to missing camera {camera_id}")]
    MissingCamera { image_id: ImageId, camera_id: CameraId },
    #[error("image {image_id} refers to missing frame {frame_id}")]
    MissingFrame { image_id: ImageId, frame_id: FrameId },
    #[error("frame {frame_id} refers to missing rig {rig_id}")]
    MissingRig { frame_id: FrameId, rig_id: RigId },
    #[error("frame {frame_id} lists image {image_id}, which does not exist")]
    FrameMissingImage { frame_id: FrameId, image_id: u64 },
    #[error("image {image_id}'s camera {camera_id} is not a sensor of rig {rig_id}")]
    CameraNotInRig { image_id: ImageId, camera_id: CameraId, rig_id: RigId },
    #[error("camera {0}: {1}")]
    InvalidCamera(CameraId, String),
    #[error("point3D {point3d_id} observes missing image {image_id}")]
    TrackMissingImage { point3d_id: Point3DId, image_id: ImageId },
    #[error("point3D {point3d_id} observes point2D {point2d_idx} of image {image_id}, which has only {num_points2d}")]
    TrackBadPoint2D { point3d_id: Point3DId, image_id: ImageId, point2d_idx: u32, num_points2d: usize },
    #[error("point3D {point3d_id} and image {image_id} point2D {point2d_idx} disagree about their link")]
    TrackLinkMismatch { point3d_id: Point3DId, image_id: ImageId, point2d_idx: u32 },
    #[error("image {image_id} point2D {point2d_idx} refers to missing point3D {point3d_id}")]
    DanglingPoint3D { image_id: ImageId, point2d_idx: u32, point3d_id: Point3DId },
    #[error("point3D {point3d_id} lists image {image_id} point2D {point2d_idx} more than once")]
    DuplicateTrackElement { point3d_id: Point3DId, image_id: ImageId, point2d_idx: u32 },
    #[error("point3D {0} has a non-finite coordinate")]
    NonFinitePoint(Point3DId),
    #[error("frame {0} has a non-finite pose")]
    NonFinitePose(FrameId),
    #[error("image {0} has a non-finite 2D point")]
    NonFinitePoint2D(ImageId),
}

impl Reconstruction {
    pub fn new() -> Self {
        Self::default()
    }

    /// The frame an image belongs to.
    pub fn frame_of(&self, image_id: ImageId) -> Option<&Frame> {
        self.images.get(&image_id).and_then(|im| self.frames.get(&im.frame_id))
    }

    /// `cam_from_world = sensor_from_rig * rig_from_world`; None if the image is unknown,
    /// unregistered, or its sensor pose in the rig is unknown.
    pub fn cam_from_world(&self, image_id: ImageId) -> Option<Rigid3> {
        let image = self.images.get(&image_id)?;
        let frame = self.frames.get(&image.frame_id)?;
        let rig_from_world = frame.rig_from_world?;
        let rig = self.rigs.get(&frame.rig_id)?;
        let sensor_from_rig = rig.sensor_from_rig(SensorId::camera(image.camera_id))?;
        Some(sensor_from_rig * rig_from_world)
    }

    pub fn is_registered(&self, image_id: ImageId) -> bool {
        self.frame_of(image_id).is_some_and(|f| f.is_registered())
    }

    /// Ids of registered images, ascending.
    pub fn registered_image_ids(&self) -> Vec<ImageId> {
        self.images.keys().copied().filter(|&id| self.is_registered(id)).collect()
    }

    /// Sets an image's pose by setting its frame's `rig_from_world`
    /// (`rig_from_world = sensor_from_rig⁻¹ * cam_from_world`). Returns false if the image,
    /// frame or rig is missing or the sensor pose is unknown.
    pub fn set_cam_from_world(&mut self, image_id: ImageId, cam_from_world: Rigid3) -> bool {
        let Some(image) = self.images.get(&image_id) else { return false };
        let camera_id = image.camera_id;
        let Some(frame) = self.frames.get(&image.frame_id) else { return false };
        let Some(rig) = self.rigs.get(&frame.rig_id) else { return false };
        let Some(sensor_from_rig) = rig.sensor_from_rig(SensorId::camera(camera_id)) else { return false };
        let frame_id = frame.frame_id;
        if let Some(f) = self.frames.get_mut(&frame_id) {
            f.rig_from_world = Some(sensor_from_rig.inverse() * cam_from_world);
        }
        true
    }

    /// Name → id map of all images.
    pub fn image_ids_by_name(&self) -> HashMap<&str, ImageId> {
        self.images.values().map(|im| (im.name.as_str(), im.image_id)).collect()
    }

    /// Adds an image with a fresh trivial rig (if its camera has none) and its own frame.
    /// Used for COLMAP 3.x models and by anything that creates single-camera images.
    /// The frame id equals the image id, the rig id equals the camera id (COLMAP's own choice
    /// when it upgrades a 3.x model).
    pub fn add_image_with_trivial_frame(&mut self, mut image: Image, cam_from_world: Option<Rigid3>) {
        let rig_id = image.camera_id;
        self.rigs.entry(rig_id).or_insert_with(|| Rig::trivial(rig_id, image.camera_id));
        let frame_id = image.image_id;
        image.frame_id = frame_id;
        self.frames.insert(
            frame_id,
            Frame {
                frame_id,
                rig_id,
                rig_from_world: cam_from_world,
                data_ids: vec![DataId { sensor_id: SensorId::camera(image.camera_id), id: image.image_id as u64 }],
            },
        );
        self.images.insert(image.image_id, image);
    }

    /// Number of observations over all 3D points.
    pub fn num_observations(&self) -> usize {
        self.points3d.values().map(|p| p.track.len()).sum()
    }

    /// Mean track length (0 for no points).
    pub fn mean_track_length(&self) -> f64 {
        if self.points3d.is_empty() {
            0.0
        } else {
            self.num_observations() as f64 / self.points3d.len() as f64
        }
    }

    /// Mean of the per-point reprojection errors stored in the model (COLMAP's
    /// `ComputeMeanReprojectionError` over stored errors), ignoring unknown (negative) ones.
    pub fn mean_stored_reprojection_error(&self) -> Option<f64> {
        let errs: Vec<f64> = self.points3d.values().map(|p| p.error).filter(|e| *e >= 0.0).collect();
        if errs.is_empty() {
            None
        } else {
            Some(errs.iter().sum::<f64>() / errs.len() as f64)
        }
    }

    /// Checks every cross-reference and every value; returns all problems found.
    ///
    /// The point2D ↔ track links (the bulk of the work on a large model) are first proven in
    /// one pass by [`Self::observation_links_consistent`]; only when that proof fails is the
    /// slower per-observation diagnosis run to list the problems.
    pub fn check_consistency(&self) -> Result<(), Vec<ConsistencyError>> {
        let mut errs = Vec::new();
        self.check_structure(&mut errs);
        if !self.observation_links_consistent() {
            self.diagnose_observation_links(&mut errs);
        }
        if errs.is_empty() {
            Ok(())
        } else {
            Err(errs)
        }
    }

    /// Cameras, rigs, frames and image → camera/frame references (no per-observation work).
    fn check_structure(&self, errs: &mut Vec<ConsistencyError>) {
        for cam in self.cameras.values() {
            if let Err(e) = cam.validate() {
                errs.push(ConsistencyError::InvalidCamera(cam.camera_id, e));
            }
        }
        for frame in self.frames.values() {
            if !self.rigs.contains_key(&frame.rig_id) {
                errs.push(ConsistencyError::MissingRig { frame_id: frame.frame_id, rig_id: frame.rig_id });
            }
            if frame.rig_from_world.is_some_and(|p| !p.is_finite()) {
                errs.push(ConsistencyError::NonFinitePose(frame.frame_id));
            }
            for d in &frame.data_ids {
                if d.sensor_id.sensor_type == SensorType::Camera
                    && (d.id > u32::MAX as u64 || !self.images.contains_key(&(d.id as u32)))
                {
                    errs.push(ConsistencyError::FrameMissingImage { frame_id: frame.frame_id, image_id: d.id });
                }
            }
        }
        for image in self.images.values() {
            if !self.cameras.contains_key(&image.camera_id) {
                errs.push(ConsistencyError::MissingCamera { image_id: image.image_id, camera_id: image.camera_id });
            }
            match self.frames.get(&image.frame_id) {
                None => {
                    errs.push(ConsistencyError::MissingFrame { image_id: image.image_id, frame_id: image.frame_id })
                }
                Some(frame) => {
                    if let Some(rig) = self.rigs.get(&frame.rig_id) {
                        if !rig.has_sensor(SensorId::camera(image.camera_id)) {
                            errs.push(ConsistencyError::CameraNotInRig {
                                image_id: image.image_id,
                                camera_id: image.camera_id,
                                rig_id: rig.rig_id,
                            });
                        }
                    }
                }
            }
        }
    }

    /// One-pass proof that all observations are finite and consistently linked: every track
    /// element names an existing point2D that points back at its point, no track repeats an
    /// element, and the number of track elements equals the number of linked point2Ds (the
    /// map track element → linked point2D is then a bijection, so no point2D dangles).
    pub fn observation_links_consistent(&self) -> bool {
        let max_id = self.images.keys().next_back().copied().unwrap_or(0) as usize;
        // Dense id table when ids are compact (the usual case), else map lookups.
        let dense: Option<Vec<Option<&Image>>> = (max_id <= 4 * self.images.len() + 1024).then(|| {
            let mut t = vec![None; max_id + 1];
            for (&id, im) in &self.images {
                t[id as usize] = Some(im);
            }
            t
        });
        let image = |id: ImageId| match &dense {
            Some(t) => t.get(id as usize).copied().flatten(),
            None => self.images.get(&id),
        };
        let mut linked = 0usize;
        for im in self.images.values() {
            for p in &im.points2d {
                if !(p.xy.x.is_finite() && p.xy.y.is_finite()) {
                    return false;
                }
                linked += p.point3d_id.is_some() as usize;
            }
        }
        let mut elements = 0usize;
        let mut sorted = Vec::new();
        for (&pid, p) in &self.points3d {
            if !(p.xyz.x.is_finite() && p.xyz.y.is_finite() && p.xyz.z.is_finite()) {
                return false;
            }
            for t in &p.track {
                let ok = image(t.image_id)
                    .and_then(|im| im.points2d.get(t.point2d_idx as usize))
                    .is_some_and(|p2| p2.point3d_id == Some(pid));
                if !ok {
                    return false;
                }
            }
            let dup = if p.track.len() <= 32 {
                p.track.iter().enumerate().any(|(k, t)| p.track[..k].contains(t))
            } else {
                sorted.clear();
                sorted.extend_from_slice(&p.track);
                sorted.sort_unstable();
                sorted.windows(2).any(|w| w[0] == w[1])
            };
            if dup {
                return false;
            }
            elements += p.track.len();
        }
        elements == linked
    }

    /// Lists every observation-link problem (slow path of [`Self::check_consistency`]).
    fn diagnose_observation_links(&self, errs: &mut Vec<ConsistencyError>) {
        for image in self.images.values() {
            if image.points2d.iter().any(|p| !p.xy.x.is_finite() || !p.xy.y.is_finite()) {
                errs.push(ConsistencyError::NonFinitePoint2D(image.image_id));
            }
            for (idx, p2) in image.points2d.iter().enumerate() {
                if let Some(pid) = p2.point3d_id {
                    match self.points3d.get(&pid) {
                        None => errs.push(ConsistencyError::DanglingPoint3D {
                            image_id: image.image_id,
                            point2d_idx: idx as u32,
                            point3d_id: pid,
                        }),
                        Some(p3) => {
                            if !p3.track.iter().any(|t| t.image_id == image.image_id && t.point2d_idx as usize == idx) {
                                errs.push(ConsistencyError::TrackLinkMismatch {
                                    point3d_id: pid,
                                    image_id: image.image_id,
                                    point2d_idx: idx as u32,
                                });
                            }
                        }
                    }
                }
            }
        }
        for (&pid, p3) in &self.points3d {
            if !p3.xyz.iter().all(|v| v.is_finite()) {
                errs.push(ConsistencyError::NonFinitePoint(pid));
            }
            let mut seen = std::collections::HashSet::with_capacity(p3.track.len());
            for t in &p3.track {
                if !seen.insert(*t) {
                    errs.push(ConsistencyError::DuplicateTrackElement {
                        point3d_id: pid,
                        image_id: t.image_id,
                        point2d_idx: t.point2d_idx,
                    });
                    continue;
                }
                match self.images.get(&t.image_id) {
                    None => errs.push(ConsistencyError::TrackMissingImage { point3d_id: pid, image_id: t.image_id }),
                    Some(im) => match im.points2d.get(t.point2d_idx as usize) {
                        None => errs.push(ConsistencyError::TrackBadPoint2D {
                            point3d_id: pid,
                            image_id: t.image_id,
                            point2d_idx: t.point2d_idx,
                            num_points2d: im.points2d.len(),
                        }),
                        Some(p2) if p2.point3d_id != Some(pid) => errs.push(ConsistencyError::TrackLinkMismatch {
                            point3d_id: pid,
                            image_id: t.image_id,
                            point2d_idx: t.point2d_idx,
                        }),
                        Some(_) => {}
                    },
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{CameraModelId, Point2D, TrackElement};
    use nalgebra::{UnitQuaternion, Vector2, Vector3};

    fn tiny() -> Reconstruction {
        let mut rec = Reconstruction::new();
        rec.cameras.insert(1, Camera::new(1, CameraModelId::SimpleRadial, 500.0, 640, 480));
        for id in 1..=2u32 {
            let image = Image {
                image_id: id,
                name: format!("{id}.png"),
                camera_id: 1,
                frame_id: 0,
                points2d: vec![Point2D { xy: Vector2::new(10.0, 20.0), point3d_id: Some(7) }],
            };
            let pose = Rigid3::new(
                UnitQuaternion::from_euler_angles(0.0, 0.1 * id as f64, 0.0),
                Vector3::new(id as f64, 0.0, 0.0),
            );
            rec.add_image_with_trivial_frame(image, Some(pose));
        }
        rec.points3d.insert(
            7,
            Point3D {
                xyz: Vector3::new(0.0, 0.0, 5.0),
                color: [1, 2, 3],
                error: 0.5,
                track: vec![TrackElement { image_id: 1, point2d_idx: 0 }, TrackElement { image_id: 2, point2d_idx: 0 }],
            },
        );
        rec
    }

    #[test]
    fn consistent_model_passes() {
        let rec = tiny();
        rec.check_consistency().unwrap();
        assert_eq!(rec.registered_image_ids(), vec![1, 2]);
        assert!((rec.cam_from_world(2).unwrap().translation.x - 2.0).abs() < 1e-15);
    }

    #[test]
    fn dangling_and_mismatched_links_are_reported() {
        let mut rec = tiny();
        rec.points3d.get_mut(&7).unwrap().track.push(TrackElement { image_id: 9, point2d_idx: 0 });
        rec.images.get_mut(&1).unwrap().points2d.push(Point2D { xy: Vector2::new(1.0, 1.0), point3d_id: Some(99) });
        let errs = rec.check_consistency().unwrap_err();
        assert!(errs.iter().any(|e| matches!(e, ConsistencyError::TrackMissingImage { image_id: 9, .. })));
        assert!(errs.iter().any(|e| matches!(e, ConsistencyError::DanglingPoint3D { point3d_id: 99, .. })));
    }

    #[test]
    fn set_pose_goes_through_frame() {
        let mut rec = tiny();
        let p = Rigid3::new(UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0), Vector3::new(0.0, 1.0, 0.0));
        assert!(rec.set_cam_from_world(1, p));
        let got = rec.cam_from_world(1).unwrap();
        assert!((got.translation - p.translation).norm() < 1e-15);
        assert!(!rec.set_cam_from_world(42, p));
    }
}
