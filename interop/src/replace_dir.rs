//! Replacing a folder as a whole: the new content is written to a temporary sibling, then the
//! two folders are exchanged, so a reader (or a crash, or `kill -9`) sees either the complete
//! old folder or the complete new one, never a mix.
//!
//! * The sibling is `.<name>.tmp-<pid>-<seq>` in the same parent (same file system, so the
//!   exchange is a rename).
//! * On Linux the exchange is one `renameat2(…, RENAME_EXCHANGE)` call: atomic. Where the file
//!   system or the OS lacks it, it is two renames (`dst → .<name>.old-…`, sibling `→ dst`);
//!   between them `dst` is briefly absent, but both folders are complete on disk.
//! * [`Carry::OtherEntries`]: whatever `dst` holds that `fill` did not write (a user's notes,
//!   the other format's model files) comes along: files and symbolic links are hard-linked (or
//!   copied where linking fails) into the sibling before the exchange, sub-folders are moved
//!   into it just before the exchange (a crash in that window leaves them in the sibling, not
//!   lost). [`Carry::Nothing`]: `dst` becomes exactly what `fill` wrote.
//! * A sub-folder of `dst` with the name of a file `fill` wrote is an error (it is not ours to
//!   drop). If `fill` fails, the sibling is removed and `dst` is untouched. No fsync: this protects
//!   against errors and killed processes, not against power loss.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// What of the existing folder survives the replacement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Carry {
    /// Only what `fill` writes.
    Nothing,
    /// Plus every entry of the old folder whose name `fill` did not write.
    OtherEntries,
}

/// A sibling path of `dst` that no other call of this process uses.
fn sibling(parent: &Path, name: &str, kind: &str) -> PathBuf {
    static SEQ: AtomicU64 = AtomicU64::new(0);
    let seq = SEQ.fetch_add(1, Ordering::Relaxed);
    parent.join(format!(".{name}.{kind}-{}-{seq}", std::process::id()))
}

/// Replaces the folder `dst` by one that `fill` writes (see the module documentation).
/// `io_error` turns a file-system error at a path into the caller's error type.
pub fn replace_dir<E>(
    dst: &Path,
    carry: Carry,
    io_error: impl Fn(&Path, io::Error) -> E,
    fill: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    // A name to put siblings next to ("." or "sub/.." have none of their own).
    let dst: PathBuf = if dst.exists() { dst.canonicalize().map_err(|e| io_error(dst, e))? } else { dst.to_path_buf() };
    let exists = dst.exists();
    if exists && !dst.is_dir() {
        return Err(io_error(&dst, io::Error::new(io::ErrorKind::AlreadyExists, "exists and is not a folder")));
    }
    let name = dst.file_name().and_then(|n| n.to_str()).unwrap_or("dir").to_string();
    let parent = match dst.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(|e| io_error(&parent, e))?;
    let tmp = sibling(&parent, &name, "tmp");
    std::fs::create_dir(&tmp).map_err(|e| io_error(&tmp, e))?;
    let result = fill(&tmp).and_then(|()| {
        if !exists {
            return std::fs::rename(&tmp, &dst).map_err(|e| io_error(&dst, e));
        }
        let subdirs = if carry == Carry::OtherEntries {
            carry_files(&dst, &tmp).map_err(|(p, e)| io_error(&p, e))?
        } else {
            vec![]
        };
        for sub in &subdirs {
            std::fs::rename(dst.join(sub), tmp.join(sub)).map_err(|e| io_error(&dst.join(sub), e))?;
        }
        exchange(&tmp, &dst, &parent, &name).map_err(|(p, e)| io_error(&p, e))
    });
    // After a successful exchange `tmp` holds the old folder; after a failure, the partial new one.
    if tmp.exists() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// Links (or copies) the files of `dst` that `tmp` lacks into `tmp`; returns the names of the
/// sub-folders of `dst` that `tmp` lacks (moved later).
fn carry_files(dst: &Path, tmp: &Path) -> Result<Vec<std::ffi::OsString>, (PathBuf, io::Error)> {
    let mut subdirs = Vec::new();
    for entry in std::fs::read_dir(dst).map_err(|e| (dst.to_path_buf(), e))? {
        let entry = entry.map_err(|e| (dst.to_path_buf(), e))?;
        let (from, to) = (entry.path(), tmp.join(entry.file_name()));
        let kind = entry.file_type().map_err(|e| (from.clone(), e))?;
        if to.symlink_metadata().is_ok() {
            // Written anew; but a folder in the way of a new file is the user's, not ours to drop.
            if kind.is_dir() && !to.is_dir() {
                return Err((
                    from,
                    io::Error::new(io::ErrorKind::AlreadyExists, "a folder is in the way of a file to write"),
                ));
            }
            continue;
        }
        if kind.is_dir() {
            subdirs.push(entry.file_name());
        } else if kind.is_symlink() {
            let target = std::fs::read_link(&from).map_err(|e| (from.clone(), e))?;
            symlink(&target, &to).map_err(|e| (to.clone(), e))?;
        } else if std::fs::hard_link(&from, &to).is_err() {
            std::fs::copy(&from, &to).map_err(|e| (from.clone(), e))?;
        }
    }
    Ok(subdirs)
}

#[cfg(unix)]
fn symlink(target: &Path, link: &Path) -> io::Result<()> {
    std::os::unix::fs::symlink(target, link)
}

#[cfg(not(unix))]
fn symlink(target: &Path, link: &Path) -> io::Result<()> {
    std::fs::copy(target, link).map(|_| ())
}

/// Swaps the folders `a` and `b` (atomically where the OS can).
fn exchange(a: &Path, b: &Path, parent: &Path, name: &str) -> Result<(), (PathBuf, io::Error)> {
    #[cfg(target_os = "linux")]
    {
        use std::ffi::CString;
        use std::os::unix::ffi::OsStrExt;
        let c = |p: &Path| CString::new(p.as_os_str().as_bytes()).map_err(|e| (p.to_path_buf(), io::Error::other(e)));
        let (ca, cb) = (c(a)?, c(b)?);
        // SAFETY: both are valid NUL-terminated paths; AT_FDCWD resolves them like rename(2).
        let rc =
            unsafe { libc::renameat2(libc::AT_FDCWD, ca.as_ptr(), libc::AT_FDCWD, cb.as_ptr(), libc::RENAME_EXCHANGE) };
        if rc == 0 {
            return Ok(());
        }
        let err = io::Error::last_os_error();
        // Not supported by this file system or kernel: fall back to two renames.
        if !matches!(err.raw_os_error(), Some(libc::EINVAL) | Some(libc::ENOSYS) | Some(libc::ENOTSUP)) {
            return Err((b.to_path_buf(), err));
        }
    }
    let old = sibling(parent, name, "old");
    std::fs::rename(b, &old).map_err(|e| (b.to_path_buf(), e))?;
    if let Err(e) = std::fs::rename(a, b) {
        let _ = std::fs::rename(&old, b);
        return Err((b.to_path_buf(), e));
    }
    // `a` now names nothing; put the old folder there so the caller removes it.
    std::fs::rename(&old, a).map_err(|e| (old.clone(), e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(p: &Path, s: &str) -> io::Result<()> {
        std::fs::write(p, s)
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> =
            std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        v.sort();
        v
    }

    #[test]
    fn new_old_and_carried_entries() {
        let root = tempfile::tempdir().unwrap();
        let dst = root.path().join("model");
        let err = |p: &Path, e: io::Error| format!("{}: {e}", p.display());
        // Created when absent.
        replace_dir(&dst, Carry::OtherEntries, err, |t| write(&t.join("a"), "1").map_err(|e| e.to_string())).unwrap();
        assert_eq!(names(&dst), ["a"]);
        // Replaced, keeping a user's file and sub-folder.
        write(&dst.join("notes.txt"), "mine").unwrap();
        std::fs::create_dir(dst.join("sub")).unwrap();
        write(&dst.join("sub/x"), "x").unwrap();
        replace_dir(&dst, Carry::OtherEntries, err, |t| write(&t.join("a"), "2").map_err(|e| e.to_string())).unwrap();
        assert_eq!(names(&dst), ["a", "notes.txt", "sub"]);
        assert_eq!(std::fs::read_to_string(dst.join("a")).unwrap(), "2");
        assert_eq!(std::fs::read_to_string(dst.join("notes.txt")).unwrap(), "mine");
        assert_eq!(std::fs::read_to_string(dst.join("sub/x")).unwrap(), "x");
        // A failing fill leaves everything as it was and no sibling behind.
        let r = replace_dir(&dst, Carry::OtherEntries, err, |t| {
            write(&t.join("a"), "3").map_err(|e| e.to_string())?;
            Err("disk full".to_string())
        });
        assert_eq!(r.unwrap_err(), "disk full");
        assert_eq!(std::fs::read_to_string(dst.join("a")).unwrap(), "2");
        assert_eq!(names(root.path()), ["model"]);
        // Carry nothing: exactly what fill wrote.
        replace_dir(&dst, Carry::Nothing, err, |t| write(&t.join("b"), "4").map_err(|e| e.to_string())).unwrap();
        assert_eq!(names(&dst), ["b"]);
        assert_eq!(names(root.path()), ["model"]);
        // A file in the way is refused and kept.
        let file = root.path().join("file");
        write(&file, "f").unwrap();
        assert!(replace_dir(&file, Carry::Nothing, err, |_| Ok(())).unwrap_err().contains("not a folder"));
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "f");
    }
}
