//! Records the program's version for `ihmpc --version` and for the `run.version` of every
//! run folder: `git describe --always --dirty` of the sources, or the crate version where git
//! or the checkout is missing (a build from a source archive). Never fails the build.

use std::path::Path;
use std::process::Command;

fn git(dir: &str, args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).current_dir(dir).output().ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8(out.stdout).ok()?.trim().to_string();
    (!text.is_empty()).then_some(text)
}

fn main() {
    let dir = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    let crate_version = std::env::var("CARGO_PKG_VERSION").unwrap_or_default();
    let version = git(&dir, &["describe", "--always", "--dirty"])
        .filter(|v| v.chars().all(|c| c.is_ascii_graphic()))
        .unwrap_or(crate_version);
    println!("cargo:rustc-env=IHMPC_VERSION={version}");
    println!("cargo:rerun-if-changed=build.rs");
    // Described again when the checkout's commit, index or the workspace's sources change.
    let mut watched = Vec::new();
    if let Some(git_dir) = git(&dir, &["rev-parse", "--absolute-git-dir"]) {
        watched.push(format!("{git_dir}/HEAD"));
        watched.push(format!("{git_dir}/index"));
        if let (Some(common), Some(head)) = (
            git(&dir, &["rev-parse", "--path-format=absolute", "--git-common-dir"]),
            git(&dir, &["symbolic-ref", "-q", "HEAD"]),
        ) {
            watched.push(format!("{common}/{head}"));
            watched.push(format!("{common}/packed-refs"));
        }
        for src in ["../ihmpc/src", "../ihmpc-paper/src", "src", "../../Cargo.toml"] {
            watched.push(format!("{dir}/{src}"));
        }
    }
    for path in watched.iter().filter(|p| Path::new(p).exists()) {
        println!("cargo:rerun-if-changed={path}");
    }
}
