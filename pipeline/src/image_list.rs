//! The images of a run: every file under the image folder (recursively) with a JPEG/PNG/TIFF
//! extension, as sorted relative names with `/` separators (COLMAP's `ImageReader` order, so
//! image ids follow the sorted names), or the names of an image-list file.

use std::path::Path;

use gluemap_interop::images::has_image_extension;

use crate::error::PipelineError;

/// The images under `dir` with an image extension, as sorted relative names with `/`.
pub fn list_images(dir: &Path) -> Result<Vec<String>, PipelineError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let rd = std::fs::read_dir(&d).map_err(|e| PipelineError::bad(format!("cannot list {}: {e}", d.display())))?;
        for entry in rd {
            let entry = entry.map_err(|e| PipelineError::bad(format!("cannot list {}: {e}", d.display())))?;
            let path = entry.path();
            let ft = entry.file_type().map_err(|e| PipelineError::bad(format!("{}: {e}", path.display())))?;
            if ft.is_dir() || (ft.is_symlink() && path.is_dir()) {
                stack.push(path);
            } else if has_image_extension(&path) {
                out.push(relative_name(dir, &path)?);
            }
        }
    }
    out.sort();
    Ok(out)
}

fn relative_name(root: &Path, path: &Path) -> Result<String, PipelineError> {
    let rel = path
        .strip_prefix(root)
        .map_err(|_| PipelineError::bad(format!("{} is outside {}", path.display(), root.display())))?;
    let parts: Option<Vec<&str>> = rel.components().map(|c| c.as_os_str().to_str()).collect();
    match parts {
        Some(p) => Ok(p.join("/")),
        None => Err(PipelineError::bad(format!("{}: the file name is not valid UTF-8", path.display()))),
    }
}

/// Names from an image-list file: one per line, blank lines and `#` comments ignored, sorted.
pub fn read_image_list(file: &Path) -> Result<Vec<String>, PipelineError> {
    let text =
        std::fs::read_to_string(file).map_err(|e| PipelineError::bad(format!("image list {}: {e}", file.display())))?;
    let mut names: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| l.replace('\\', "/"))
        .collect();
    names.sort();
    names.dedup();
    Ok(names)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listing_is_sorted_relative_and_filtered() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        for f in ["b.jpg", "a.PNG", "sub/c.tif", "notes.txt", "db.db"] {
            std::fs::write(dir.path().join(f), b"x").unwrap();
        }
        assert_eq!(list_images(dir.path()).ok().unwrap(), vec!["a.PNG", "b.jpg", "sub/c.tif"]);
    }
}
