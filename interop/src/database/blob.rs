//! Pure encoders/decoders of COLMAP's database blobs (all little-endian, no header).
//!
//! Decoders take the raw bytes (a NULL column is an empty slice) plus, for the
//! `rows × cols` tables, the stored dimensions; they check every size before allocating and
//! never panic, whatever the input (they are fuzzing targets).
//!
//! | blob | layout |
//! | --- | --- |
//! | `keypoints.data` | rows × cols f32, row-major (COLMAP `FeatureKeypointsBlob`) |
//! | `descriptors.data` | rows × cols u8, row-major (`FeatureDescriptors`) |
//! | `matches.data`, `two_view_geometries.data` | rows × 2 u32, row-major (`FeatureMatchesBlob`) |
//! | `cameras.params` | n × f64, n = the model's parameter count |
//! | `F`, `E`, `H` | 9 × f64 row-major (COLMAP transposes its column-major Eigen matrices) |
//! | `qvec` / `tvec` | 4 × f64 (w, x, y, z) / 3 × f64 |
//! | `rig_sensors.sensor_from_rig` | 7 × f64: qw qx qy qz tx ty tz |
//! | `pose_priors.position`, `gravity` / `position_covariance` | 3 × f64 / 9 × f64 column-major |
//! | `two_view_geometries.camera1/2` | u32 camera_id, i32 model_id, u64 width, u64 height, u8 has_prior_focal_length, u64 num_params, num_params × f64 |
//!
//! The camera layout was established by writing cameras through pycolmap 4.2.1's
//! `Database.write_two_view_geometry` and dumping the blobs (ids, 2³³-sized widths and
//! parameter counts all land where listed).

use gluemap_core::scene::{Camera, CameraModelId, Rigid3};
use nalgebra::{Matrix3, Vector3};

use super::error::DecodeError;
use super::types::{Descriptors, Keypoints, Matches, KEYPOINT_COLS};

/// Checked `rows * cols * elem_size` for stored (signed) dimensions.
fn expected_bytes(what: &'static str, rows: i64, cols: i64, elem_size: usize) -> Result<(usize, usize, usize), DecodeError> {
    if rows < 0 || cols < 0 {
        return Err(DecodeError::NegativeDimensions { what, rows, cols });
    }
    let too_large = DecodeError::DimensionsTooLarge { what, rows, cols };
    let r = usize::try_from(rows).map_err(|_| too_large.clone())?;
    let c = usize::try_from(cols).map_err(|_| too_large.clone())?;
    let n = r.checked_mul(c).and_then(|n| n.checked_mul(elem_size)).ok_or(too_large)?;
    Ok((r, c, n))
}

fn check_size(what: &'static str, rows: i64, cols: i64, elem_size: usize, bytes: &[u8]) -> Result<(usize, usize), DecodeError> {
    let (r, c, n) = expected_bytes(what, rows, cols, elem_size)?;
    if bytes.len() != n {
        return Err(DecodeError::BlobSize { what, rows, cols, elem_size, expected: n, actual: bytes.len() });
    }
    Ok((r, c))
}

/// `keypoints.data`: rows × cols f32. `cols` must be 2, 4 or 6 (COLMAP's
/// `FeatureKeypointsFromBlob`); an empty row set may have any of those or 0.
pub fn decode_keypoints_blob(bytes: &[u8], rows: i64, cols: i64) -> Result<Keypoints, DecodeError> {
    if !(KEYPOINT_COLS.contains(&cols) || (rows == 0 && cols == 0)) {
        return Err(DecodeError::UnsupportedCols { what: "keypoints", cols, allowed: KEYPOINT_COLS });
    }
    let (r, c) = check_size("keypoints", rows, cols, 4, bytes)?;
    let data = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    Ok(Keypoints { rows: r, cols: c, data })
}

/// `descriptors.data`: rows × cols bytes; `type_` is the `descriptors.type` value.
pub fn decode_descriptors_blob(bytes: &[u8], rows: i64, cols: i64, type_: i32) -> Result<Descriptors, DecodeError> {
    let (r, c) = check_size("descriptors", rows, cols, 1, bytes)?;
    Ok(Descriptors { rows: r, cols: c, data: bytes.to_vec(), type_ })
}

/// `matches.data` / `two_view_geometries.data`: rows × 2 u32 (`FeatureMatchesFromBlob`
/// requires cols = 2; an empty set may also say cols = 0).
pub fn decode_matches_blob(bytes: &[u8], rows: i64, cols: i64) -> Result<Matches, DecodeError> {
    if !(cols == 2 || (rows == 0 && cols == 0)) {
        return Err(DecodeError::UnsupportedCols { what: "matches", cols, allowed: &[2] });
    }
    check_size("matches", rows, cols, 4, bytes)?;
    let m = bytes
        .chunks_exact(8)
        .map(|b| [u32::from_le_bytes([b[0], b[1], b[2], b[3]]), u32::from_le_bytes([b[4], b[5], b[6], b[7]])])
        .collect();
    Ok(Matches(m))
}

/// A blob of exactly `N` f64 values.
pub fn decode_f64_array<const N: usize>(bytes: &[u8], what: &'static str) -> Result<[f64; N], DecodeError> {
    if bytes.len() != N * 8 {
        return Err(DecodeError::FixedBlobSize { what, expected: N * 8, actual: bytes.len() });
    }
    let mut out = [0.0; N];
    for (o, b) in out.iter_mut().zip(bytes.chunks_exact(8)) {
        *o = f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
    }
    Ok(out)
}

/// A blob of f64 values of any count (multiple of 8 bytes).
pub fn decode_f64_vec(bytes: &[u8], what: &'static str) -> Result<Vec<f64>, DecodeError> {
    if !bytes.len().is_multiple_of(8) {
        return Err(DecodeError::Invalid(format!("{what}: blob has {} bytes, not a whole number of f64 values", bytes.len())));
    }
    Ok(bytes.chunks_exact(8).map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])).collect())
}

/// `cameras.params`: exactly `model.num_params()` f64 values (COLMAP's `ReadCameraRow`).
pub fn decode_camera_params_blob(bytes: &[u8], model: CameraModelId) -> Result<Vec<f64>, DecodeError> {
    let params = decode_f64_vec(bytes, "camera params")?;
    if params.len() != model.num_params() {
        return Err(DecodeError::ParamCount { model, expected: model.num_params(), actual: params.len() });
    }
    Ok(params)
}

/// `F`/`E`/`H`: 9 f64, row-major.
pub fn decode_matrix3_row_major(bytes: &[u8], what: &'static str) -> Result<Matrix3<f64>, DecodeError> {
    Ok(Matrix3::from_row_slice(&decode_f64_array::<9>(bytes, what)?))
}

/// `pose_priors.position_covariance`: 9 f64, column-major.
pub fn decode_matrix3_col_major(bytes: &[u8], what: &'static str) -> Result<Matrix3<f64>, DecodeError> {
    Ok(Matrix3::from_column_slice(&decode_f64_array::<9>(bytes, what)?))
}

pub fn decode_vector3(bytes: &[u8], what: &'static str) -> Result<Vector3<f64>, DecodeError> {
    Ok(Vector3::from(decode_f64_array::<3>(bytes, what)?))
}

/// `qvec` (w, x, y, z) + `tvec` into a rigid transform, values kept exactly.
pub fn decode_qvec_tvec(qvec: &[u8], tvec: &[u8]) -> Result<Rigid3, DecodeError> {
    let q = decode_f64_array::<4>(qvec, "qvec")?;
    let t = decode_f64_array::<3>(tvec, "tvec")?;
    Ok(Rigid3::from_colmap(q, t))
}

/// `rig_sensors.sensor_from_rig`: 7 f64 `qw qx qy qz tx ty tz`.
pub fn decode_rigid3_blob(bytes: &[u8]) -> Result<Rigid3, DecodeError> {
    let v = decode_f64_array::<7>(bytes, "sensor_from_rig")?;
    Ok(Rigid3::from_colmap([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]]))
}

/// A little-endian cursor that reports truncation instead of panicking.
struct Reader<'a> {
    bytes: &'a [u8],
    offset: usize,
    what: &'static str,
}

impl<'a> Reader<'a> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let end = self.offset.checked_add(N);
        match end.and_then(|e| self.bytes.get(self.offset..e)) {
            Some(s) => {
                let mut out = [0u8; N];
                out.copy_from_slice(s);
                self.offset += N;
                Ok(out)
            }
            None => Err(DecodeError::Truncated { what: self.what, offset: self.offset, needed: N, len: self.bytes.len() }),
        }
    }
}

/// `two_view_geometries.camera1/camera2`: `u32 camera_id | i32 model_id | u64 width |
/// u64 height | u8 has_prior_focal_length | u64 num_params | num_params × f64`.
/// The parameter count must match the model; trailing bytes are an error.
pub fn decode_camera_blob(bytes: &[u8]) -> Result<Camera, DecodeError> {
    let mut r = Reader { bytes, offset: 0, what: "camera blob" };
    let camera_id = u32::from_le_bytes(r.take::<4>()?);
    let model_id = i32::from_le_bytes(r.take::<4>()?);
    let width = u64::from_le_bytes(r.take::<8>()?);
    let height = u64::from_le_bytes(r.take::<8>()?);
    let prior = r.take::<1>()?[0];
    let num_params = u64::from_le_bytes(r.take::<8>()?);
    let model = CameraModelId::from_id(model_id)?;
    let rest = &bytes[r.offset..];
    let needed = usize::try_from(num_params).ok().and_then(|n| n.checked_mul(8));
    match needed {
        Some(n) if n == rest.len() => {}
        Some(n) if n > rest.len() => {
            return Err(DecodeError::Truncated { what: "camera blob", offset: r.offset, needed: n, len: bytes.len() })
        }
        Some(n) => return Err(DecodeError::TrailingBytes { what: "camera blob", offset: r.offset + n, extra: rest.len() - n }),
        None => {
            return Err(DecodeError::Truncated { what: "camera blob", offset: r.offset, needed: usize::MAX, len: bytes.len() })
        }
    }
    let params = decode_camera_params_blob(rest, model)?;
    if prior > 1 {
        return Err(DecodeError::Invalid(format!("camera blob: has_prior_focal_length byte is {prior}, expected 0 or 1")));
    }
    Ok(Camera { camera_id, model, width, height, params, has_prior_focal_length: prior == 1 })
}

// ---------------------------------------------------------------------------------------------
// Encoders (the exact inverses of the decoders).

pub fn encode_f32s(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

pub fn encode_f64s(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

pub fn encode_matches(matches: &[[u32; 2]]) -> Vec<u8> {
    matches.iter().flat_map(|[a, b]| a.to_le_bytes().into_iter().chain(b.to_le_bytes())).collect()
}

/// 9 f64, row-major.
pub fn encode_matrix3_row_major(m: &Matrix3<f64>) -> Vec<u8> {
    let mut v = Vec::with_capacity(72);
    for r in 0..3 {
        for c in 0..3 {
            v.extend_from_slice(&m[(r, c)].to_le_bytes());
        }
    }
    v
}

/// 9 f64, column-major (nalgebra's storage order).
pub fn encode_matrix3_col_major(m: &Matrix3<f64>) -> Vec<u8> {
    encode_f64s(m.as_slice())
}

pub fn encode_vector3(v: &Vector3<f64>) -> Vec<u8> {
    encode_f64s(v.as_slice())
}

/// 7 f64 `qw qx qy qz tx ty tz`.
pub fn encode_rigid3_blob(p: &Rigid3) -> Vec<u8> {
    let mut v = encode_f64s(&p.quat_wxyz());
    v.extend(encode_f64s(&p.translation_array()));
    v
}

/// The camera blob of [`decode_camera_blob`].
pub fn encode_camera_blob(c: &Camera) -> Vec<u8> {
    let mut v = Vec::with_capacity(33 + 8 * c.params.len());
    v.extend_from_slice(&c.camera_id.to_le_bytes());
    v.extend_from_slice(&c.model.id().to_le_bytes());
    v.extend_from_slice(&c.width.to_le_bytes());
    v.extend_from_slice(&c.height.to_le_bytes());
    v.push(u8::from(c.has_prior_focal_length));
    v.extend_from_slice(&(c.params.len() as u64).to_le_bytes());
    v.extend(encode_f64s(&c.params));
    v
}

/// Index and value of the first non-finite element, if any.
pub fn first_non_finite<'a>(values: impl IntoIterator<Item = &'a f64>) -> Option<(usize, f64)> {
    values.into_iter().copied().enumerate().find(|(_, v)| !v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn keypoints_roundtrip_and_size_checks() {
        let vals = [1.5f32, -2.25, 3.0, 4.0, f32::MIN_POSITIVE, 1e30];
        let blob = encode_f32s(&vals);
        let k = decode_keypoints_blob(&blob, 1, 6).unwrap();
        assert_eq!(k.data, vals);
        let k2 = decode_keypoints_blob(&blob, 3, 2).unwrap();
        assert_eq!(k2.xy(2), Some([f32::MIN_POSITIVE, 1e30]));
        // NaN payloads survive bit for bit.
        let nan = f32::from_bits(0x7fc0_1234);
        let k3 = decode_keypoints_blob(&encode_f32s(&[nan, 0.0]), 1, 2).unwrap();
        assert_eq!(k3.data[0].to_bits(), 0x7fc0_1234);
        // Empty, NULL data.
        assert_eq!(decode_keypoints_blob(&[], 0, 6).unwrap().rows, 0);
        assert_eq!(decode_keypoints_blob(&[], 0, 0).unwrap().rows, 0);
    }

    #[test]
    fn keypoints_corrupt_inputs() {
        let blob = encode_f32s(&[0.0; 6]);
        assert!(matches!(decode_keypoints_blob(&blob[..23], 1, 6), Err(DecodeError::BlobSize { expected: 24, actual: 23, .. })));
        assert!(matches!(decode_keypoints_blob(&blob, 2, 6), Err(DecodeError::BlobSize { expected: 48, .. })));
        assert!(matches!(decode_keypoints_blob(&blob, 2, 3), Err(DecodeError::UnsupportedCols { cols: 3, .. })));
        assert!(matches!(decode_keypoints_blob(&blob, -1, 6), Err(DecodeError::NegativeDimensions { .. })));
        assert!(matches!(decode_keypoints_blob(&blob, i64::MAX, 6), Err(DecodeError::DimensionsTooLarge { .. })));
        assert!(decode_keypoints_blob(&[], 5, 6).is_err());
        let e = decode_keypoints_blob(&blob[..23], 1, 6).unwrap_err().to_string();
        assert!(e.contains("23 bytes") && e.contains("24"), "{e}");
    }

    #[test]
    fn descriptors_and_matches() {
        let d = decode_descriptors_blob(&[1, 2, 3, 4, 5, 6], 2, 3, 0).unwrap();
        assert_eq!(d.row(1), Some(&[4u8, 5, 6][..]));
        assert!(decode_descriptors_blob(&[1, 2, 3], 2, 3, 0).is_err());
        assert!(decode_descriptors_blob(&[], i64::MAX, i64::MAX, 0).is_err());

        let m = vec![[0u32, 7], [u32::MAX, 3]];
        let blob = encode_matches(&m);
        assert_eq!(decode_matches_blob(&blob, 2, 2).unwrap().0, m);
        assert!(decode_matches_blob(&blob, 2, 3).is_err());
        assert!(decode_matches_blob(&blob[..15], 2, 2).is_err());
        assert!(decode_matches_blob(&blob, 1, 2).is_err());
        assert!(decode_matches_blob(&[], 0, 2).unwrap().is_empty());
        assert!(decode_matches_blob(&[], 0, 0).unwrap().is_empty());
    }

    #[test]
    fn matrices_are_row_major_and_covariance_column_major() {
        let m = Matrix3::new(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0);
        let row = encode_matrix3_row_major(&m);
        assert_eq!(decode_f64_array::<9>(&row, "F").unwrap(), [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        assert_eq!(decode_matrix3_row_major(&row, "F").unwrap(), m);
        let col = encode_matrix3_col_major(&m);
        assert_eq!(decode_f64_array::<9>(&col, "cov").unwrap(), [0.0, 3.0, 6.0, 1.0, 4.0, 7.0, 2.0, 5.0, 8.0]);
        assert_eq!(decode_matrix3_col_major(&col, "cov").unwrap(), m);
        assert!(matches!(
            decode_matrix3_row_major(&row[..64], "F"),
            Err(DecodeError::FixedBlobSize { expected: 72, actual: 64, .. })
        ));
    }

    #[test]
    fn rigid_blob_is_wxyz_then_t() {
        let p = Rigid3::new(UnitQuaternion::from_euler_angles(0.3, -0.1, 0.7), Vector3::new(1.0, -2.0, 3.5));
        let b = encode_rigid3_blob(&p);
        assert_eq!(b.len(), 56);
        assert_eq!(decode_f64_array::<7>(&b, "x").unwrap()[0], p.rotation.quaternion().w);
        let q = decode_rigid3_blob(&b).unwrap();
        assert_eq!(q.quat_wxyz(), p.quat_wxyz());
        assert_eq!(q.translation_array(), p.translation_array());
        assert!(decode_rigid3_blob(&b[..55]).is_err());
        let r = decode_qvec_tvec(&b[..32], &b[32..]).unwrap();
        assert_eq!(r.quat_wxyz(), p.quat_wxyz());
    }

    #[test]
    fn camera_blob_matches_pycolmap_bytes() {
        // Bytes of a SIMPLE_PINHOLE camera (id unset = u32::MAX, 100 x 80, prior focal,
        // params 1, 2, 3) as pycolmap 4.2.1 writes them into two_view_geometries.camera1.
        let hex = "ffffffff0000000064000000000000005000000000000000010300000000000000\
                   000000000000f03f00000000000000400000000000000840";
        let bytes: Vec<u8> = (0..hex.len() / 2).map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap()).collect();
        let c = decode_camera_blob(&bytes).unwrap();
        assert_eq!(c.camera_id, u32::MAX);
        assert_eq!(c.model, CameraModelId::SimplePinhole);
        assert_eq!((c.width, c.height), (100, 80));
        assert!(c.has_prior_focal_length);
        assert_eq!(c.params, vec![1.0, 2.0, 3.0]);
        assert_eq!(encode_camera_blob(&c), bytes);
    }

    #[test]
    fn camera_blob_corrupt_inputs() {
        let c = Camera::new(3, CameraModelId::OpenCv, 500.0, 640, 480);
        let b = encode_camera_blob(&c);
        assert_eq!(decode_camera_blob(&b).unwrap(), c);
        for cut in [0, 3, 10, 32, 33, b.len() - 1] {
            assert!(decode_camera_blob(&b[..cut]).is_err(), "cut at {cut}");
        }
        let mut extra = b.clone();
        extra.push(0);
        assert!(matches!(decode_camera_blob(&extra), Err(DecodeError::TrailingBytes { .. })));
        let mut bad_model = b.clone();
        bad_model[4..8].copy_from_slice(&99i32.to_le_bytes());
        assert!(matches!(decode_camera_blob(&bad_model), Err(DecodeError::CameraModel(_))));
        let mut huge = b.clone();
        huge[25..33].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(decode_camera_blob(&huge).is_err());
        let mut wrong_count = b[..33].to_vec();
        wrong_count[25..33].copy_from_slice(&2u64.to_le_bytes());
        wrong_count.extend(encode_f64s(&[1.0, 2.0]));
        assert!(matches!(decode_camera_blob(&wrong_count), Err(DecodeError::ParamCount { .. })));
    }

    #[test]
    fn camera_params_count_checked() {
        assert_eq!(decode_camera_params_blob(&encode_f64s(&[1.0, 2.0, 3.0]), CameraModelId::SimplePinhole).unwrap().len(), 3);
        assert!(decode_camera_params_blob(&encode_f64s(&[1.0, 2.0]), CameraModelId::SimplePinhole).is_err());
        assert!(decode_camera_params_blob(&[0u8; 7], CameraModelId::SimplePinhole).is_err());
    }

    /// A cheap deterministic fuzz: random bytes and dimensions never panic.
    #[test]
    fn decoders_never_panic_on_garbage() {
        let mut state = 0x1234_5678_9abc_def0u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for _ in 0..2000 {
            let len = (next() % 80) as usize;
            let bytes: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            let rows = (next() % 7) as i64 - 1;
            let cols = (next() % 8) as i64 - 1;
            let _ = decode_keypoints_blob(&bytes, rows, cols);
            let _ = decode_descriptors_blob(&bytes, rows, cols, 0);
            let _ = decode_matches_blob(&bytes, rows, cols);
            let _ = decode_camera_blob(&bytes);
            let _ = decode_rigid3_blob(&bytes);
            let _ = decode_matrix3_row_major(&bytes, "F");
            let _ = decode_f64_vec(&bytes, "x");
        }
    }
}
