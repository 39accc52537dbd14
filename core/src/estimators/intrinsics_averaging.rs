//! Intrinsics averaging (paper §3.3: "the median of all inferred focal lengths per physical
//! camera"; reference-notes.md §10).
//!
//! * **Buckets** ([`IntrinsicsMode`]): `shared` — one camera per distinct image size (the
//!   reference's default `SHARED`); `per-folder` — one per (folder of the image name, size);
//!   `per-image` — one per image. Buckets are numbered in order of first appearance.
//! * **Averaging**: every sample (one per image per star it appears in) of a bucket is
//!   collected; for single-focal camera models `fx = fy = (fx + fy)/2` per sample first; the
//!   result is the element-wise median of `fx`, `fy`, `cx`, `cy` — for an even count the
//!   lower of the two middle values (torch's `median`, as the reference). An empty bucket has
//!   no result.
//! * **Known intrinsics** (from the config or a COLMAP database) replace the average of their
//!   bucket and are marked fixed, unless `refine_known` is set: then the known values are
//!   still used (averaging never overrides a calibration) but marked refinable for the later
//!   bundle adjustment.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use crate::scene::{Camera, CameraModelId, ImageId};

/// Intrinsics inferred for one image in one star (pixels of the original image).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntrinsicsSample {
    pub fx: f64,
    pub fy: f64,
    pub principal_point: Option<[f64; 2]>,
}

/// How images are grouped into physical cameras.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IntrinsicsMode {
    #[default]
    Shared,
    PerFolder,
    PerImage,
}

impl IntrinsicsMode {
    pub fn name(self) -> &'static str {
        match self {
            Self::Shared => "shared",
            Self::PerFolder => "per-folder",
            Self::PerImage => "per-image",
        }
    }
}

impl fmt::Display for IntrinsicsMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for IntrinsicsMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().replace('_', "-").as_str() {
            "shared" => Ok(Self::Shared),
            "per-folder" => Ok(Self::PerFolder),
            "per-image" | "per-camera" => Ok(Self::PerImage),
            _ => Err(format!("unknown intrinsics mode '{s}' (shared, per-folder, per-image)")),
        }
    }
}

/// What bucketing needs to know about an image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageShape<'a> {
    pub image_id: ImageId,
    /// `/`-separated name relative to the image folder.
    pub name: &'a str,
    pub width: u64,
    pub height: u64,
}

/// The bucket of every image (parallel to `images`) and the number of buckets, numbered in
/// order of first appearance.
pub fn intrinsics_buckets(images: &[ImageShape<'_>], mode: IntrinsicsMode) -> (Vec<usize>, usize) {
    let mut keys: BTreeMap<(String, u64, u64), usize> = BTreeMap::new();
    let mut out = Vec::with_capacity(images.len());
    for (k, im) in images.iter().enumerate() {
        let key = match mode {
            IntrinsicsMode::Shared => (String::new(), im.width, im.height),
            IntrinsicsMode::PerFolder => {
                let folder = im.name.rsplit_once('/').map(|(d, _)| d).unwrap_or("");
                (folder.to_string(), im.width, im.height)
            }
            IntrinsicsMode::PerImage => (format!("{k}"), im.width, im.height),
        };
        let next = keys.len();
        out.push(*keys.entry(key).or_insert(next));
    }
    (out, keys.len())
}

/// The averaged (or known) intrinsics of one bucket.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AveragedIntrinsics {
    pub fx: f64,
    pub fy: f64,
    /// Median principal point of the samples that had one (or the known one).
    pub principal_point: Option<[f64; 2]>,
    pub num_samples: usize,
    /// Known intrinsics that later stages must keep fixed.
    pub fixed: bool,
    /// Whether the values come from known intrinsics rather than the average.
    pub known: bool,
}

impl AveragedIntrinsics {
    /// Writes focal length(s) and principal point into `camera`'s parameters (a single-focal
    /// model gets `(fx + fy)/2`); distortion parameters are left as they are.
    pub fn apply_to(&self, camera: &mut Camera) {
        let f = camera.model.focal_length_idxs();
        if f.len() == 1 {
            camera.params[f[0]] = 0.5 * (self.fx + self.fy);
        } else if f.len() >= 2 {
            camera.params[f[0]] = self.fx;
            camera.params[f[1]] = self.fy;
        }
        if let Some([cx, cy]) = self.principal_point {
            let [ix, iy] = camera.model.principal_point_idxs();
            camera.params[ix] = cx;
            camera.params[iy] = cy;
        }
    }
}

/// Whether a camera model has a single focal length (SIMPLE_* and the like).
pub fn is_single_focal(model: CameraModelId) -> bool {
    model.focal_length_idxs().len() == 1
}

/// torch's median: the lower middle element for even counts.
fn lower_median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    Some(v[(v.len() - 1) / 2])
}

/// Averages `samples` (bucket, sample) into `num_buckets` results (see the module docs).
/// `single_focal[b]` says whether bucket `b`'s camera model has one focal length. Samples with
/// a non-finite or non-positive focal length are ignored.
pub fn average_intrinsics(
    samples: &[(usize, IntrinsicsSample)],
    num_buckets: usize,
    single_focal: &[bool],
    known: &BTreeMap<usize, IntrinsicsSample>,
    refine_known: bool,
) -> Vec<Option<AveragedIntrinsics>> {
    let mut fx: Vec<Vec<f64>> = vec![Vec::new(); num_buckets];
    let mut fy: Vec<Vec<f64>> = vec![Vec::new(); num_buckets];
    let mut cx: Vec<Vec<f64>> = vec![Vec::new(); num_buckets];
    let mut cy: Vec<Vec<f64>> = vec![Vec::new(); num_buckets];
    for &(b, s) in samples {
        if b >= num_buckets || !(s.fx.is_finite() && s.fy.is_finite() && s.fx > 0.0 && s.fy > 0.0) {
            continue;
        }
        let (x, y) = if single_focal.get(b).copied().unwrap_or(false) {
            let f = 0.5 * (s.fx + s.fy);
            (f, f)
        } else {
            (s.fx, s.fy)
        };
        fx[b].push(x);
        fy[b].push(y);
        if let Some([px, py]) = s.principal_point {
            if px.is_finite() && py.is_finite() {
                cx[b].push(px);
                cy[b].push(py);
            }
        }
    }
    (0..num_buckets)
        .map(|b| {
            let n = fx[b].len();
            if let Some(k) = known.get(&b) {
                return Some(AveragedIntrinsics {
                    fx: k.fx,
                    fy: k.fy,
                    principal_point: k.principal_point,
                    num_samples: n,
                    fixed: !refine_known,
                    known: true,
                });
            }
            let x = lower_median(&mut fx[b])?;
            let y = lower_median(&mut fy[b])?;
            let pp = match (lower_median(&mut cx[b]), lower_median(&mut cy[b])) {
                (Some(a), Some(c)) => Some([a, c]),
                _ => None,
            };
            Some(AveragedIntrinsics { fx: x, fy: y, principal_point: pp, num_samples: n, fixed: false, known: false })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(fx: f64, fy: f64) -> IntrinsicsSample {
        IntrinsicsSample { fx, fy, principal_point: Some([fx / 10.0, fy / 10.0]) }
    }

    #[test]
    fn median_rejects_outliers_and_takes_lower_middle() {
        // 5 good samples near 500, 4 outliers: the median stays in the good set.
        let samples: Vec<_> =
            [500.0, 501.0, 499.0, 502.0, 498.0, 50.0, 5000.0, 4000.0, 3.0].iter().map(|&f| (0, s(f, f))).collect();
        let out = average_intrinsics(&samples, 1, &[false], &BTreeMap::new(), false);
        let a = out[0].unwrap();
        assert_eq!(a.fx, 500.0);
        assert_eq!(a.num_samples, 9);
        // Even count: lower middle.
        let out = average_intrinsics(&[(0, s(1.0, 1.0)), (0, s(3.0, 3.0))], 1, &[false], &BTreeMap::new(), false);
        assert_eq!(out[0].unwrap().fx, 1.0);
    }

    #[test]
    fn single_focal_averages_fx_fy_first() {
        let samples = [(0, s(100.0, 200.0)), (0, s(110.0, 210.0)), (0, s(90.0, 190.0))];
        let simple = average_intrinsics(&samples, 1, &[true], &BTreeMap::new(), false)[0].unwrap();
        assert_eq!((simple.fx, simple.fy), (150.0, 150.0));
        let pinhole = average_intrinsics(&samples, 1, &[false], &BTreeMap::new(), false)[0].unwrap();
        assert_eq!((pinhole.fx, pinhole.fy), (100.0, 200.0));
        assert_eq!(pinhole.principal_point, Some([10.0, 20.0]));
    }

    #[test]
    fn known_intrinsics_win_and_empty_buckets_are_none() {
        let mut known = BTreeMap::new();
        known.insert(1, IntrinsicsSample { fx: 700.0, fy: 700.0, principal_point: None });
        let out = average_intrinsics(&[(0, s(1.0, 1.0)), (1, s(5.0, 5.0))], 3, &[false; 3], &known, false);
        assert!(out[0].is_some() && out[2].is_none());
        let k = out[1].unwrap();
        assert!(k.known && k.fixed && k.fx == 700.0);
        let refine = average_intrinsics(&[(1, s(5.0, 5.0))], 2, &[false; 2], &known, true);
        assert!(!refine[1].unwrap().fixed && refine[1].unwrap().fx == 700.0);
    }

    #[test]
    fn buckets_follow_the_mode() {
        let ims = [
            ImageShape { image_id: 1, name: "a/1.jpg", width: 640, height: 480 },
            ImageShape { image_id: 2, name: "b/2.jpg", width: 640, height: 480 },
            ImageShape { image_id: 3, name: "a/3.jpg", width: 320, height: 240 },
            ImageShape { image_id: 4, name: "a/4.jpg", width: 640, height: 480 },
        ];
        assert_eq!(intrinsics_buckets(&ims, IntrinsicsMode::Shared), (vec![0, 0, 1, 0], 2));
        assert_eq!(intrinsics_buckets(&ims, IntrinsicsMode::PerFolder), (vec![0, 1, 2, 0], 3));
        assert_eq!(intrinsics_buckets(&ims, IntrinsicsMode::PerImage), (vec![0, 1, 2, 3], 4));
        assert_eq!("per_folder".parse::<IntrinsicsMode>(), Ok(IntrinsicsMode::PerFolder));
        assert!("x".parse::<IntrinsicsMode>().is_err());
    }

    #[test]
    fn applies_to_camera_models() {
        let a = AveragedIntrinsics {
            fx: 100.0,
            fy: 120.0,
            principal_point: Some([5.0, 6.0]),
            num_samples: 1,
            fixed: false,
            known: false,
        };
        let mut c = Camera::new(1, CameraModelId::SimpleRadial, 1.0, 10, 10);
        a.apply_to(&mut c);
        assert_eq!(&c.params[..3], &[110.0, 5.0, 6.0]);
        let mut p = Camera::new(1, CameraModelId::Pinhole, 1.0, 10, 10);
        a.apply_to(&mut p);
        assert_eq!(p.params, vec![100.0, 120.0, 5.0, 6.0]);
    }
}
