//! COLMAP's `TwoViewGeometry::ConfigurationType`: what kind of two-view relation a verified image
//! pair has (the `config` column of COLMAP's `two_view_geometries` table).

use std::fmt;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TwoViewGeometryConfig {
    Undefined = 0,
    Degenerate = 1,
    Calibrated = 2,
    Uncalibrated = 3,
    Planar = 4,
    Panoramic = 5,
    PlanarOrPanoramic = 6,
    Watermark = 7,
    Multiple = 8,
    CalibratedRig = 9,
}

impl TwoViewGeometryConfig {
    pub const ALL: [Self; 10] = [
        Self::Undefined,
        Self::Degenerate,
        Self::Calibrated,
        Self::Uncalibrated,
        Self::Planar,
        Self::Panoramic,
        Self::PlanarOrPanoramic,
        Self::Watermark,
        Self::Multiple,
        Self::CalibratedRig,
    ];

    /// The configuration with COLMAP's integer id `v`, if there is one.
    pub fn from_id(v: i64) -> Option<Self> {
        Self::ALL.iter().copied().find(|c| c.id() as i64 == v)
    }

    pub fn id(self) -> i32 {
        self as i32
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Undefined => "UNDEFINED",
            Self::Degenerate => "DEGENERATE",
            Self::Calibrated => "CALIBRATED",
            Self::Uncalibrated => "UNCALIBRATED",
            Self::Planar => "PLANAR",
            Self::Panoramic => "PANORAMIC",
            Self::PlanarOrPanoramic => "PLANAR_OR_PANORAMIC",
            Self::Watermark => "WATERMARK",
            Self::Multiple => "MULTIPLE",
            Self::CalibratedRig => "CALIBRATED_RIG",
        }
    }

    /// Whether the pair carries usable epipolar geometry (not undefined, degenerate, watermark
    /// or multiple), as COLMAP's `MaybeDecomposeRelativePoses` tests.
    pub fn is_valid(self) -> bool {
        !matches!(self, Self::Undefined | Self::Degenerate | Self::Watermark | Self::Multiple)
    }
}

impl fmt::Display for TwoViewGeometryConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_round_trip() {
        for c in TwoViewGeometryConfig::ALL {
            assert_eq!(TwoViewGeometryConfig::from_id(c.id() as i64), Some(c));
        }
        assert_eq!(TwoViewGeometryConfig::from_id(10), None);
        assert_eq!(TwoViewGeometryConfig::PlanarOrPanoramic.to_string(), "PLANAR_OR_PANORAMIC");
    }
}
