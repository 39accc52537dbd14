//! PLY export of a reconstruction's 3D points, as COLMAP's `Reconstruction::ExportPLY`
//! (pycolmap `export_PLY`) writes it:
//!
//! ```text
//! ply
//! format binary_little_endian 1.0
//! element vertex N
//! property float x
//! property float y
//! property float z
//! property uchar red
//! property uchar green
//! property uchar blue
//! end_header
//! N × { f32 x, f32 y, f32 z, u8 r, u8 g, u8 b }        (15 bytes per vertex)
//! ```
//!
//! Coordinates are rounded to `f32` (round-to-nearest, like COLMAP's `static_cast<float>`).
//! COLMAP writes the points in its hash-map order; we write them by ascending point id, so
//! the files hold the same vertices, possibly in another order.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use gluemap_core::scene::Reconstruction;

#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: byte {offset}: {problem}")]
    Format { path: PathBuf, offset: u64, problem: String },
}

/// One vertex of a points PLY.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlyPoint {
    pub xyz: [f32; 3],
    pub color: [u8; 3],
}

const HEADER_TAIL: &str = "property float x\nproperty float y\nproperty float z\n\
property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";

/// Writes the points of `rec` (ascending id) as binary little-endian PLY, atomically
/// (temporary file in the same directory, then rename).
pub fn write_points_ply(rec: &Reconstruction, path: &Path) -> Result<(), PlyError> {
    let io_err = |p: &Path, source| PlyError::Io { path: p.to_path_buf(), source };
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "points.ply".into());
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let file = std::fs::File::options().write(true).create_new(true).open(&tmp)?;
        let mut w = BufWriter::with_capacity(1 << 20, file);
        write!(w, "ply\nformat binary_little_endian 1.0\nelement vertex {}\n{HEADER_TAIL}", rec.points3d.len())?;
        let mut rec_buf = [0u8; 15];
        for p in rec.points3d.values() {
            for (i, v) in [p.xyz.x, p.xyz.y, p.xyz.z].iter().enumerate() {
                rec_buf[i * 4..i * 4 + 4].copy_from_slice(&(*v as f32).to_le_bytes());
            }
            rec_buf[12..15].copy_from_slice(&p.color);
            w.write_all(&rec_buf)?;
        }
        w.flush()
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(&tmp, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(path, e)
    })
}

/// Reads a PLY in exactly the layout [`write_points_ply`] (and COLMAP) writes.
pub fn read_points_ply(path: &Path) -> Result<Vec<PlyPoint>, PlyError> {
    let bytes = std::fs::read(path).map_err(|source| PlyError::Io { path: path.to_path_buf(), source })?;
    points_ply_from_bytes(&bytes).map_err(|(offset, problem)| PlyError::Format {
        path: path.to_path_buf(),
        offset,
        problem,
    })
}

/// Parses the bytes of a points PLY; errors are `(byte offset, problem)`.
pub fn points_ply_from_bytes(bytes: &[u8]) -> Result<Vec<PlyPoint>, (u64, String)> {
    let end = bytes.windows(11).position(|w| w == b"end_header\n").ok_or((0, "no 'end_header' line".to_string()))? + 11;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| (0, "header is not UTF-8".to_string()))?;
    let mut lines = header.lines();
    let mut expect = |want: &str, offset: u64| -> Result<(), (u64, String)> {
        match lines.next() {
            Some(l) if l == want => Ok(()),
            other => Err((offset, format!("expected '{want}', found {:?}", other.unwrap_or("end of header")))),
        }
    };
    expect("ply", 0)?;
    expect("format binary_little_endian 1.0", 0)?;
    let count_line = lines.next().ok_or((0, "missing element line".to_string()))?;
    let n: u64 = count_line
        .strip_prefix("element vertex ")
        .and_then(|s| s.parse().ok())
        .ok_or((0, format!("expected 'element vertex N', found '{count_line}'")))?;
    for want in HEADER_TAIL.lines() {
        let mut e = |w: &str| match lines.next() {
            Some(l) if l == w => Ok(()),
            other => Err((0u64, format!("expected '{w}', found {:?}", other.unwrap_or("end of header")))),
        };
        e(want)?;
    }
    let body = &bytes[end..];
    if Some(body.len() as u64) != n.checked_mul(15) {
        return Err((
            end as u64,
            format!("{n} vertices need {} bytes, the file has {}", n.saturating_mul(15), body.len()),
        ));
    }
    let (chunks, _) = body.as_chunks::<15>();
    Ok(chunks
        .iter()
        .map(|c| {
            let f = |o: usize| f32::from_le_bytes([c[o], c[o + 1], c[o + 2], c[o + 3]]);
            PlyPoint { xyz: [f(0), f(4), f(8)], color: [c[12], c[13], c[14]] }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use gluemap_core::scene::Point3D;
    use nalgebra::Vector3;

    #[test]
    fn roundtrip_and_errors() {
        let mut rec = Reconstruction::new();
        for (id, x) in [(3u64, 0.1f64), (1, -2.5e10), (2, 1.0 / 3.0)] {
            rec.points3d.insert(
                id,
                Point3D { xyz: Vector3::new(x, 2.0 * x, -x), color: [id as u8, 7, 255], error: 0.0, track: vec![] },
            );
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("points.ply");
        write_points_ply(&rec, &path).unwrap();
        let pts = read_points_ply(&path).unwrap();
        assert_eq!(pts.len(), 3);
        assert_eq!(pts[0], PlyPoint { xyz: [-2.5e10, -5e10, 2.5e10], color: [1, 7, 255] });
        assert_eq!(pts[1].xyz[0], (1.0f64 / 3.0) as f32);
        assert_eq!(pts[2].color, [3, 7, 255]);
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.starts_with(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"));
        assert!(points_ply_from_bytes(&bytes[..bytes.len() - 1]).is_err());
        assert!(points_ply_from_bytes(b"ply\nformat ascii 1.0\nend_header\n").is_err());
        assert!(points_ply_from_bytes(b"garbage").is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary left");
    }
}
