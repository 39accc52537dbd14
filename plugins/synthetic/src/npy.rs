//! A reader of 2-D float32 `.npy` arrays (NumPy format versions 1–3, little-endian `<f4`,
//! C order) — the depth maps of a scene folder (`DIR/depth/<image>.npy`, H × W z-depth).
//!
//! Format (numpy.lib.format): magic `\x93NUMPY`, major, minor, header length (u16 for v1,
//! u32 for v2/v3), an ASCII dict `{'descr': '<f4', 'fortran_order': False, 'shape': (H, W), }`
//! padded with spaces, then the raw data.

use std::path::Path;

use crate::SyntheticError;

/// A row-major H × W float32 array.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyF32 {
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

/// Reads `path`; any deviation from a 2-D little-endian float32 C-order array is an error
/// naming the file.
pub fn read_npy_f32(path: &Path) -> Result<NpyF32, SyntheticError> {
    let bytes =
        std::fs::read(path).map_err(|e| SyntheticError::Io { path: path.to_path_buf(), message: e.to_string() })?;
    parse_npy_f32(&bytes).map_err(|message| SyntheticError::BadFile { path: path.to_path_buf(), message })
}

fn parse_npy_f32(bytes: &[u8]) -> Result<NpyF32, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (bad magic)".into());
    }
    let major = bytes[6];
    let (header_len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated header".into());
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let header = bytes.get(start..start + header_len).ok_or("truncated header")?;
    let header = std::str::from_utf8(header).map_err(|_| "header is not text")?;
    let field = |name: &str| -> Result<&str, String> {
        let key = format!("'{name}':");
        let at = header.find(&key).ok_or(format!("header has no '{name}'"))?;
        Ok(header[at + key.len()..].trim_start())
    };
    let descr = field("descr")?;
    if !(descr.starts_with("'<f4'") || descr.starts_with("'float32'")) {
        return Err(format!("dtype {} is not little-endian float32 ('<f4')", descr.split(',').next().unwrap_or("")));
    }
    if !field("fortran_order")?.starts_with("False") {
        return Err("Fortran-order arrays are not supported".into());
    }
    let shape = field("shape")?;
    let close = shape.find(')').ok_or("bad shape")?;
    let dims: Vec<usize> = shape[1..close]
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().map_err(|_| format!("bad shape entry '{s}'")))
        .collect::<Result<_, _>>()?;
    if dims.len() != 2 {
        return Err(format!("array has {} dimensions, a depth map has 2 (H, W)", dims.len()));
    }
    let (height, width) = (dims[0], dims[1]);
    let n = height.checked_mul(width).ok_or("shape overflows")?;
    let data_bytes = &bytes[start + header_len..];
    if data_bytes.len() != 4 * n {
        return Err(format!("{} data bytes, shape ({height}, {width}) needs {}", data_bytes.len(), 4 * n));
    }
    let data = data_bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    Ok(NpyF32 { height, width, data })
}

/// Writes a 2-D float32 `.npy` (version 1) to `path` via a temporary file and a rename.
pub fn write_npy_f32(path: &Path, height: usize, width: usize, data: &[f32]) -> Result<(), SyntheticError> {
    let io = |e: std::io::Error| SyntheticError::Io { path: path.to_path_buf(), message: e.to_string() };
    if data.len() != height * width {
        return Err(SyntheticError::BadOption(format!("{} values for a {height} × {width} array", data.len())));
    }
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({height}, {width}), }}");
    // Pad so that magic + version + length + header + '\n' is a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + 4 * data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let tmp = path.with_extension("npy.tmp");
    std::fs::write(&tmp, &out).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.npy");
        let data: Vec<f32> = (0..12).map(|v| v as f32 * 0.5).collect();
        write_npy_f32(&p, 3, 4, &data).unwrap();
        let a = read_npy_f32(&p).unwrap();
        assert_eq!((a.height, a.width), (3, 4));
        assert_eq!(a.data, data);
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(bytes.len() % 4, 0);
        assert!(parse_npy_f32(&bytes[..bytes.len() - 4]).unwrap_err().contains("data bytes"));
        let mut f8 = bytes.clone();
        let at = f8.windows(3).position(|w| w == b"<f4").unwrap();
        f8[at + 2] = b'8';
        assert!(parse_npy_f32(&f8).unwrap_err().contains("float32"));
        assert!(parse_npy_f32(b"hello world").unwrap_err().contains("magic"));
        let err = read_npy_f32(&dir.path().join("missing.npy")).unwrap_err();
        assert!(err.to_string().contains("missing.npy"), "{err}");
    }
}
