//! The named evaluation protocols.

use std::fmt;
use std::str::FromStr;

use super::error::EvalError;

/// How pairs are formed, how a pair's error is measured and how the AUC is integrated.
/// See the [module documentation](super) for the exact definitions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Protocol {
    /// All unordered pairs of GT images, unregistered ones penalised with 180°, COLMAP's
    /// benchmark AUC (trapezoidal, [`super::auc::auc_colmap`]).
    #[default]
    Colmap,
    /// The colmap protocol's pairs and errors with the exact integral of the recall step
    /// function ([`super::auc::auc_exact`]; what `colmap` reported before it followed
    /// COLMAP's `compute_auc`).
    ColmapStep,
    /// VGGT's evaluation: pairs of registered images, sign-invariant translation angle,
    /// 1°-histogram AUC.
    Vggt,
    /// The official GLUEMAP `benchmark/evaluate.py` (to compare with the paper's numbers).
    GluemapRef,
}

impl Protocol {
    pub const ALL: [Protocol; 4] = [Protocol::Colmap, Protocol::ColmapStep, Protocol::Vggt, Protocol::GluemapRef];

    /// The protocol's name as accepted by [`FromStr`]: `colmap`, `colmap-step`, `vggt`,
    /// `gluemap-ref`.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Colmap => "colmap",
            Protocol::ColmapStep => "colmap-step",
            Protocol::Vggt => "vggt",
            Protocol::GluemapRef => "gluemap-ref",
        }
    }
}

impl fmt::Display for Protocol {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Protocol {
    type Err = EvalError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Protocol::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| EvalError::UnknownProtocol(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for p in Protocol::ALL {
            assert_eq!(p.name().parse::<Protocol>().unwrap(), p);
            assert_eq!(p.to_string(), p.name());
        }
        assert_eq!(Protocol::default(), Protocol::Colmap);
    }

    #[test]
    fn unknown_name_is_an_error() {
        assert_eq!("Colmap".parse::<Protocol>(), Err(EvalError::UnknownProtocol("Colmap".into())));
        assert!("gluemap_ref".parse::<Protocol>().is_err());
        assert!("colmap_step".parse::<Protocol>().is_err());
    }
}
