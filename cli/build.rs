//! Embeds the git commit into `gluemap --version`: `0.1.0 (git 1a2b3c4d5e6f)`, with
//! `, modified` when tracked files differed from that commit at build time, and `git unknown`
//! when built outside a git checkout (a tarball or `cargo install` from a registry).

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let package = env!("CARGO_PKG_VERSION");
    let hash = git(&["rev-parse", "--short=12", "HEAD"]);
    let modified = git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    let version = match hash {
        Some(h) if modified => format!("{package} (git {h}, modified)"),
        Some(h) => format!("{package} (git {h})"),
        None => format!("{package} (git unknown)"),
    };
    println!("cargo:rustc-env=GLUEMAP_VERSION={version}");
    // Rebuild when a commit moves HEAD or the index changes (git add, commit, checkout).
    if let Some(dir) = git(&["rev-parse", "--git-dir"]) {
        println!("cargo:rerun-if-changed={dir}/HEAD");
        println!("cargo:rerun-if-changed={dir}/index");
        println!("cargo:rerun-if-changed={dir}/packed-refs");
        if let Some(reference) = git(&["symbolic-ref", "-q", "HEAD"]) {
            println!("cargo:rerun-if-changed={dir}/{reference}");
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}
