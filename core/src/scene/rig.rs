//! Rigs and frames (COLMAP 4.x).
//!
//! A rig is a set of sensors with fixed relative poses (`sensor_from_rig`); one sensor is the
//! reference (its pose is the identity). A frame is one capture instant of a rig: it holds the
//! rig's pose `rig_from_world` and the data (images) taken then. An image's pose is
//! `cam_from_world = sensor_from_rig * rig_from_world`. Models from COLMAP 3.x, which have
//! neither, get one trivial rig per camera and one frame per image.

use super::rigid3::Rigid3;

pub type RigId = u32;
pub type FrameId = u32;

/// COLMAP's `SensorType`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SensorType {
    Invalid = -1,
    Camera = 0,
    Imu = 1,
}

impl SensorType {
    pub fn from_i32(v: i32) -> Option<Self> {
        match v {
            -1 => Some(Self::Invalid),
            0 => Some(Self::Camera),
            1 => Some(Self::Imu),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Invalid => "INVALID",
            Self::Camera => "CAMERA",
            Self::Imu => "IMU",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "INVALID" => Some(Self::Invalid),
            "CAMERA" => Some(Self::Camera),
            "IMU" => Some(Self::Imu),
            _ => None,
        }
    }
}

/// COLMAP's `sensor_t`: a sensor type and an id (for cameras, the camera id).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SensorId {
    pub sensor_type: SensorType,
    pub id: u32,
}

impl SensorId {
    pub fn camera(camera_id: u32) -> Self {
        Self { sensor_type: SensorType::Camera, id: camera_id }
    }
}

/// COLMAP's `data_t`: which sensor produced the datum, and the datum's id (for cameras, the image id).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct DataId {
    pub sensor_id: SensorId,
    pub id: u64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub rig_id: RigId,
    pub ref_sensor_id: SensorId,
    /// Non-reference sensors with their `sensor_from_rig` pose (None when unknown), in file order.
    pub non_ref_sensors: Vec<(SensorId, Option<Rigid3>)>,
}

impl Rig {
    /// A rig with a single camera as its reference sensor.
    pub fn trivial(rig_id: RigId, camera_id: u32) -> Self {
        Self { rig_id, ref_sensor_id: SensorId::camera(camera_id), non_ref_sensors: Vec::new() }
    }

    pub fn num_sensors(&self) -> usize {
        1 + self.non_ref_sensors.len()
    }

    pub fn has_sensor(&self, sensor: SensorId) -> bool {
        self.ref_sensor_id == sensor || self.non_ref_sensors.iter().any(|(s, _)| *s == sensor)
    }

    /// `sensor_from_rig` of a sensor: identity for the reference; None if unknown or absent.
    pub fn sensor_from_rig(&self, sensor: SensorId) -> Option<Rigid3> {
        if sensor == self.ref_sensor_id {
            return Some(Rigid3::identity());
        }
        self.non_ref_sensors.iter().find(|(s, _)| *s == sensor).and_then(|(_, p)| *p)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub frame_id: FrameId,
    pub rig_id: RigId,
    /// The rig's pose; None while the frame is not registered.
    pub rig_from_world: Option<Rigid3>,
    /// Data captured in this frame, in file order.
    pub data_ids: Vec<DataId>,
}

impl Frame {
    pub fn is_registered(&self) -> bool {
        self.rig_from_world.is_some()
    }
}
