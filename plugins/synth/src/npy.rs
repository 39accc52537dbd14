//! A minimal reader and writer of NumPy `.npy` files (format version 1.0) for 2-D float32
//! arrays — the depth maps of a scene folder.
//!
//! Layout (NumPy's `numpy/lib/format.py`, "NPY format version 1.0"): the magic `\x93NUMPY`,
//! version bytes `1 0`, a little-endian u16 header length, then an ASCII Python dict literal
//! `{'descr': '<f4', 'fortran_order': False, 'shape': (H, W), }` padded with spaces and a
//! final `\n` so that magic + length + header is a multiple of 64 bytes, then the H·W values,
//! little-endian, row-major (C order).

use std::io::{Read, Write};
use std::path::Path;

use crate::SynthError;

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// A row-major `height × width` float32 array.
#[derive(Debug, Clone, PartialEq)]
pub struct Array2F32 {
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

/// Encodes a `height × width` float32 array as `.npy` bytes.
pub fn encode_f32(height: usize, width: usize, data: &[f32]) -> Vec<u8> {
    assert_eq!(data.len(), height * width, "npy: data length does not match the shape");
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({height}, {width}), }}");
    let unpadded = MAGIC.len() + 2 + 2 + header.len() + 1;
    header.extend(std::iter::repeat_n(' ', unpadded.next_multiple_of(64) - unpadded));
    header.push('\n');
    let mut out = Vec::with_capacity(MAGIC.len() + 4 + header.len() + 4 * data.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Writes `.npy` bytes to `w`.
pub fn write_f32(w: &mut impl Write, height: usize, width: usize, data: &[f32]) -> std::io::Result<()> {
    w.write_all(&encode_f32(height, width, data))
}

/// Decodes a 2-D little-endian float32 C-order `.npy` file; `what` names it in errors.
pub fn decode_f32(bytes: &[u8], what: &Path) -> Result<Array2F32, SynthError> {
    let bad = |problem: String| SynthError::BadFile { path: what.to_path_buf(), problem };
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(bad("not a .npy file (no \\x93NUMPY magic)".into()));
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (header_len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12),
        _ => return Err(bad(format!("unsupported .npy version {major}.{minor}"))),
    };
    let header = bytes.get(start..start + header_len).ok_or_else(|| bad("truncated .npy header".into()))?;
    let header = std::str::from_utf8(header).map_err(|_| bad("the .npy header is not text".into()))?;
    let value_of = |key: &str| -> Option<&str> {
        let k = header.find(&format!("'{key}'"))?;
        let rest = header[k + key.len() + 2..].trim_start().strip_prefix(':')?.trim_start();
        Some(rest)
    };
    let descr = value_of("descr").ok_or_else(|| bad("the .npy header has no 'descr'".into()))?;
    if !(descr.starts_with("'<f4'") || descr.starts_with("'float32'")) {
        return Err(bad(format!("expected little-endian float32 ('<f4'), the header says {}", header.trim())));
    }
    let fortran = value_of("fortran_order").ok_or_else(|| bad("the .npy header has no 'fortran_order'".into()))?;
    if !fortran.starts_with("False") {
        return Err(bad("Fortran-order arrays are not supported".into()));
    }
    let shape = value_of("shape").ok_or_else(|| bad("the .npy header has no 'shape'".into()))?;
    let inner = shape.strip_prefix('(').and_then(|s| s.split(')').next()).ok_or_else(|| bad("bad 'shape'".into()))?;
    let dims: Vec<usize> = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().map_err(|_| bad(format!("bad dimension '{s}' in 'shape'"))))
        .collect::<Result<_, _>>()?;
    let [height, width] = dims[..] else {
        return Err(bad(format!("expected a 2-D array, the shape is {dims:?}")));
    };
    let body = &bytes[start + header_len..];
    let n = height.checked_mul(width).ok_or_else(|| bad("shape overflows".into()))?;
    if body.len() != 4 * n {
        return Err(bad(format!(
            "{}x{} float32 needs {} data bytes, the file has {}",
            height,
            width,
            4 * n,
            body.len()
        )));
    }
    let data = body.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    Ok(Array2F32 { height, width, data })
}

/// Reads a depth map written by [`write_f32`] (or NumPy's `np.save` of a float32 2-D array).
pub fn read_f32(path: &Path) -> Result<Array2F32, SynthError> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| SynthError::Io { path: path.to_path_buf(), source })?;
    decode_f32(&bytes, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_and_aligned_header() {
        let data: Vec<f32> = (0..12).map(|i| i as f32 * 0.5 - 1.0).collect();
        let bytes = encode_f32(3, 4, &data);
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        assert_eq!(bytes[10 + header_len - 1], b'\n');
        let a = decode_f32(&bytes, Path::new("x.npy")).unwrap();
        assert_eq!((a.height, a.width), (3, 4));
        assert_eq!(a.data, data);
    }

    #[test]
    fn corrupt_files_are_errors() {
        let bytes = encode_f32(2, 2, &[1.0; 4]);
        assert!(decode_f32(&bytes[..bytes.len() - 1], Path::new("t.npy")).is_err());
        assert!(decode_f32(b"hello world", Path::new("t.npy")).is_err());
        let mut f8 = bytes.clone();
        let k = f8.windows(3).position(|w| w == b"<f4").unwrap();
        f8[k + 2] = b'8';
        assert!(matches!(decode_f32(&f8, Path::new("t.npy")), Err(SynthError::BadFile { .. })));
    }
}
