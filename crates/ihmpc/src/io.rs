//! File output that is never half-written: write to a temporary file beside the target, then
//! rename it into place; and output folders that hold one run, whole, or clearly not
//! ([`RunDir`]: a run is built in a fresh sibling folder and swapped in at the end).

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

fn io_err(path: &Path, source: std::io::Error) -> Error {
    Error::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Write `bytes` to `path` atomically (temporary file in the same folder, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(|e| io_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(path, e)
    })
}

/// Serialise `value` as pretty JSON and write it atomically to `path`.
pub fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let mut s = serde_json::to_string_pretty(value)
        .map_err(|e| Error::invalid(path.display().to_string(), e.to_string()))?;
    s.push('\n');
    write_atomic(path, s.as_bytes())
}

/// Read a whole file to a string, naming the path on failure.
pub fn read_to_string(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| io_err(path, e))
}

/// Create the folder `path` (and its parents) if needed and check that a file can be written
/// in it (a probe file, removed again), so that a run can refuse its output folder before any
/// work.
pub fn writable_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).map_err(|e| io_err(path, e))?;
    let probe = path.join(format!(".write-probe.tmp{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| io_err(path, e))?;
    std::fs::remove_file(&probe).map_err(|e| io_err(&probe, e))
}

/// The name of a run folder's manifest ([`RunManifest`]), written last, just before the folder
/// is swapped in.
pub const RUN_MANIFEST: &str = "run.json";

/// The `format` of [`RUN_MANIFEST`]: name and version number.
pub const RUN_MANIFEST_FORMAT: &str = "ihmpc-run-1";

/// What made a run folder: recorded as the `run` object of the run's summary and of its
/// manifest `run.json`, the same in both.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunInfo {
    /// Fresh for every run ([`new_run_id`]): the microseconds since 1970 and the process id in
    /// hexadecimal, and a counter within the process. Two folders with the same id hold the
    /// same run.
    pub id: String,
    /// The program's version: `git describe --always --dirty` of its sources when it was
    /// built, or the crate version where git or the checkout was missing.
    pub version: String,
    /// The command line, program name first.
    pub command: Vec<String>,
    /// Every setting the run used, defaults filled in.
    pub settings: serde_json::Value,
}

impl RunInfo {
    /// A new run (fresh [`new_run_id`]) of the program at `version` invoked as `command`; no
    /// settings yet ([`RunInfo::with_settings`]).
    pub fn new(version: impl Into<String>, command: Vec<String>) -> Self {
        RunInfo {
            id: new_run_id(),
            version: version.into(),
            command,
            settings: serde_json::Value::Null,
        }
    }

    /// The same run with `settings` recorded.
    pub fn with_settings<T: Serialize + ?Sized>(&self, settings: &T) -> Result<Self> {
        Ok(RunInfo {
            settings: serde_json::to_value(settings)
                .map_err(|e| Error::invalid("settings", e.to_string()))?,
            ..self.clone()
        })
    }
}

/// A fresh run id: `<microseconds since 1970>-<process id>-<counter>`, each in hexadecimal (for
/// example `6243f0a1b2c3d-1f2e-0`); only letters, digits and `-`, so that it can name a folder.
pub fn new_run_id() -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let micros = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros())
        .unwrap_or(0);
    format!(
        "{micros:x}-{:x}-{:x}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// `run.json`: the run and every file of the folder, written last.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunManifest {
    /// [`RUN_MANIFEST_FORMAT`].
    pub format: String,
    /// The run (the `run` object of its summary).
    pub run: RunInfo,
    /// Every other file of the folder, path relative to it (`/`-separated), sorted.
    pub files: Vec<RunFile>,
}

/// One file of a run folder.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunFile {
    /// Path relative to the folder, `/`-separated.
    pub path: String,
    /// Size in bytes.
    pub bytes: u64,
}

/// An output folder that holds one run, whole, or is left as it was.
///
/// [`RunDir::begin`] checks the target `D` and creates a fresh staging folder
/// `D.tmp-<run id>` beside it (same parent, so same filesystem); the run writes into
/// [`RunDir::path`]; [`RunDir::finish`] writes the manifest `run.json` ([`RunManifest`]) and
/// swaps the staging folder in: `D` is renamed to `D.old-<run id>`, the staging folder to `D`,
/// and the old folder is removed. A run that fails before (an error, a dropped `RunDir`) has
/// its staging folder removed; a run killed before leaves `D` untouched and its staging folder
/// as the only trace, which the next run into `D` removes once the process that made it has
/// ended (on Linux, where `/proc` tells; elsewhere it stays, ignored). No file of one run is
/// ever beside a file of another, and a re-run that writes fewer files (no figures) keeps none
/// of the old ones.
///
/// An existing `D` is replaced only if it is empty, holds a `run.json` of this format, or
/// holds nothing but names an earlier run of the command writes (a folder of a version before
/// the manifest); any other folder, or a file, is refused before any work.
#[derive(Debug)]
pub struct RunDir {
    target: PathBuf,
    staging: PathBuf,
    run: RunInfo,
    known: Vec<String>,
    /// Keep the staging folder when dropped (finished, or kept for the user).
    keep: bool,
}

fn invalid_path(path: &Path, reason: impl Into<String>) -> Error {
    Error::invalid(path.display().to_string(), reason)
}

impl RunDir {
    /// Check `target` and create the staging folder for `run` (its id names it). `known`: the
    /// names a run of the command writes at the top of its folder (see the type's docs).
    pub fn begin(target: &Path, run: &RunInfo, known: &[&str]) -> Result<Self> {
        if run.id.is_empty() || !run.id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-') {
            return Err(Error::invalid(
                "run.id",
                format!("must be letters, digits and `-`, got {:?}", run.id),
            ));
        }
        let (parent, name) = split_target(target)?;
        std::fs::create_dir_all(&parent).map_err(|e| io_err(&parent, e))?;
        let known: Vec<String> = known.iter().map(|s| s.to_string()).collect();
        check_replaceable(target, &known)?;
        remove_stale(&parent, &name, target);
        let staging = parent.join(format!("{name}.tmp-{}", run.id));
        std::fs::create_dir(&staging).map_err(|e| Error::Io {
            path: format!(
                "{} (creating its staging folder {})",
                target.display(),
                staging.display()
            ),
            source: e,
        })?;
        Ok(RunDir {
            target: target.to_path_buf(),
            staging,
            run: run.clone(),
            known,
            keep: false,
        })
    }

    /// The folder to write the run into (the staging folder).
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The run.
    pub fn run(&self) -> &RunInfo {
        &self.run
    }

    /// Write `run.json` and swap the staging folder in as the target. On an error the target
    /// is as it was and the complete run stays in the staging folder, which the error names.
    pub fn finish(mut self) -> Result<RunManifest> {
        let keep = |e: Error, staging: &Path| {
            Error::invalid(
                "out",
                format!("{e}; the complete run is left in {}", staging.display()),
            )
        };
        let mut files = Vec::new();
        list_files(&self.staging, "", &mut files)?;
        files.retain(|f| f.path != RUN_MANIFEST);
        files.sort_by(|a, b| a.path.cmp(&b.path));
        let manifest = RunManifest {
            format: RUN_MANIFEST_FORMAT.into(),
            run: self.run.clone(),
            files,
        };
        write_json(&self.staging.join(RUN_MANIFEST), &manifest)?;
        self.keep = true;
        // The target may have changed during the run: check it again.
        check_replaceable(&self.target, &self.known).map_err(|e| keep(e, &self.staging))?;
        let (parent, name) = split_target(&self.target)?;
        let old = parent.join(format!("{name}.old-{}", self.run.id));
        let moved = match std::fs::rename(&self.target, &old) {
            Ok(()) => true,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
            Err(e) => return Err(keep(io_err(&self.target, e), &self.staging)),
        };
        if let Err(e) = std::fs::rename(&self.staging, &self.target) {
            if moved {
                let _ = std::fs::rename(&old, &self.target);
            }
            return Err(keep(io_err(&self.target, e), &self.staging));
        }
        if moved {
            // A leftover (a removal that failed or was interrupted) goes with the next run.
            let _ = std::fs::remove_dir_all(&old);
        }
        Ok(manifest)
    }
}

impl Drop for RunDir {
    fn drop(&mut self) {
        if !self.keep {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

/// The parent folder (`.` for a bare name) and the file name of an output folder.
fn split_target(target: &Path) -> Result<(PathBuf, String)> {
    let name = target
        .file_name()
        .and_then(|n| n.to_str())
        .filter(|n| !n.is_empty() && *n != "." && *n != "..")
        .ok_or_else(|| {
            invalid_path(
                target,
                "must name a folder (a path ending in a UTF-8 name, not `.`, `..` or `/`)",
            )
        })?;
    let parent = target
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    Ok((parent.to_path_buf(), name.to_string()))
}

/// An error unless `target` is absent, an empty folder, a run folder (`run.json` of this
/// format) or a folder of nothing but the `known` names (and `.name.tmp*` leftovers of
/// [`write_atomic`]).
fn check_replaceable(target: &Path, known: &[String]) -> Result<()> {
    let meta = match std::fs::metadata(target) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io_err(target, e)),
    };
    if !meta.is_dir() {
        return Err(invalid_path(target, "exists and is not a folder"));
    }
    let manifest = target.join(RUN_MANIFEST);
    if manifest.is_file() {
        let ok = read_to_string(&manifest)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| {
                v.get("format")
                    .and_then(|f| f.as_str())
                    .map(|f| f == RUN_MANIFEST_FORMAT)
            })
            .unwrap_or(false);
        if ok {
            return Ok(());
        }
        return Err(invalid_path(
            target,
            format!(
                "holds a {RUN_MANIFEST} that is not an ihmpc run manifest ({RUN_MANIFEST_FORMAT}): not replacing it; give a new or empty folder"
            ),
        ));
    }
    for entry in std::fs::read_dir(target).map_err(|e| io_err(target, e))? {
        let entry = entry.map_err(|e| io_err(target, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let leftover = name.starts_with('.') && name.contains(".tmp");
        if !leftover && !known.contains(&name) {
            return Err(invalid_path(
                target,
                format!(
                    "the folder holds `{name}`, which no run of this command writes, and no {RUN_MANIFEST}: not replacing it; give a new or empty folder, or remove it"
                ),
            ));
        }
    }
    Ok(())
}

/// Whether process `pid` is running, where the system tells (`/proc` on Linux).
fn process_alive(pid: u32) -> Option<bool> {
    let proc = Path::new("/proc");
    if cfg!(target_os = "linux") && proc.join("self").exists() {
        Some(proc.join(pid.to_string()).exists())
    } else {
        None
    }
}

/// Remove the staging folders `name.tmp-<id>` of runs into `parent/name` whose process has
/// ended, and their `name.old-<id>` folders once the target exists again.
fn remove_stale(parent: &Path, name: &str, target: &Path) {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for entry in entries.flatten() {
        let file = entry.file_name();
        let Some(file) = file.to_str() else { continue };
        let Some(rest) = file.strip_prefix(name) else {
            continue;
        };
        let (id, old) = if let Some(id) = rest.strip_prefix(".tmp-") {
            (id, false)
        } else if let Some(id) = rest.strip_prefix(".old-") {
            (id, true)
        } else {
            continue;
        };
        let fields: Vec<&str> = id.split('-').collect();
        let hex = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_hexdigit());
        if fields.len() != 3 || !fields.iter().all(|f| hex(f)) {
            continue;
        }
        let Ok(pid) = u32::from_str_radix(fields[1], 16) else {
            continue;
        };
        if process_alive(pid) != Some(false) || (old && !target.exists()) {
            continue;
        }
        let _ = std::fs::remove_dir_all(entry.path());
    }
}

/// Every regular file under `dir`, with its path relative to the run folder (`prefix`).
fn list_files(dir: &Path, prefix: &str, out: &mut Vec<RunFile>) -> Result<()> {
    for entry in std::fs::read_dir(dir).map_err(|e| io_err(dir, e))? {
        let entry = entry.map_err(|e| io_err(dir, e))?;
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let rel = if prefix.is_empty() {
            name
        } else {
            format!("{prefix}/{name}")
        };
        let meta = entry.metadata().map_err(|e| io_err(&path, e))?;
        if meta.is_dir() {
            list_files(&path, &rel, out)?;
        } else {
            out.push(RunFile {
                path: rel,
                bytes: meta.len(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writable_dir_creates_a_folder_and_refuses_an_unwritable_one() {
        let dir = std::env::temp_dir().join(format!("ihmpc-io-{}", std::process::id()));
        writable_dir(&dir.join("a/b")).unwrap();
        assert!(dir.join("a/b").is_dir());
        assert_eq!(std::fs::read_dir(dir.join("a/b")).unwrap().count(), 0);
        let e = writable_dir(Path::new("/proc/ihmpc-no-such-folder")).unwrap_err();
        assert!(e.to_string().contains("/proc/ihmpc-no-such-folder"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn run(dir: &Path) -> RunDir {
        RunDir::begin(dir, &RunInfo::new("test", vec!["ihmpc".into()]), &["a.txt"]).unwrap()
    }

    #[test]
    fn a_run_folder_is_swapped_in_whole_and_an_unfinished_one_leaves_no_trace() {
        let base = std::env::temp_dir().join(format!("ihmpc-io-run-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let target = base.join("out");
        let entries = || {
            let mut v: Vec<String> = std::fs::read_dir(&base)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        };
        // First run: a file and a sub-folder.
        let first = run(&target);
        assert!(first.path().starts_with(&base) && first.path() != target);
        write_atomic(&first.path().join("a.txt"), b"one").unwrap();
        write_atomic(&first.path().join("sub/b.txt"), b"two").unwrap();
        let m = first.finish().unwrap();
        let paths: Vec<&str> = m.files.iter().map(|f| f.path.as_str()).collect();
        assert_eq!(paths, ["a.txt", "sub/b.txt"]);
        assert_eq!(entries(), ["out"]);
        let on_disk: RunManifest =
            serde_json::from_str(&read_to_string(&target.join(RUN_MANIFEST)).unwrap()).unwrap();
        assert_eq!(on_disk, m);
        // A run dropped unfinished (an error) leaves the folder and nothing else.
        let failed = run(&target);
        write_atomic(&failed.path().join("a.txt"), b"failed").unwrap();
        drop(failed);
        assert_eq!(entries(), ["out"]);
        assert_eq!(std::fs::read(target.join("a.txt")).unwrap(), b"one");
        // A second run with fewer files replaces the whole folder.
        let second = run(&target);
        assert_ne!(second.run().id, m.run.id);
        write_atomic(&second.path().join("a.txt"), b"three").unwrap();
        second.finish().unwrap();
        assert_eq!(entries(), ["out"]);
        assert!(!target.join("sub").exists());
        assert_eq!(std::fs::read(target.join("a.txt")).unwrap(), b"three");
        // A staging folder of a process that has ended goes with the next run; one of a
        // running process stays.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let stale = base.join(format!("out.tmp-1-{dead:x}-0"));
        let live = base.join(format!("out.tmp-1-{:x}-99", std::process::id()));
        std::fs::create_dir_all(&stale).unwrap();
        std::fs::create_dir_all(&live).unwrap();
        drop(run(&target));
        if process_alive(dead) == Some(false) {
            assert!(!stale.exists());
        }
        assert!(live.exists());
        let _ = std::fs::remove_dir_all(&base);
    }

    #[test]
    fn a_folder_that_is_not_a_run_is_not_replaced() {
        let base = std::env::temp_dir().join(format!("ihmpc-io-foreign-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(base.join("mine")).unwrap();
        std::fs::write(base.join("mine/notes.txt"), b"keep").unwrap();
        let info = RunInfo::new("test", vec![]);
        let e = RunDir::begin(&base.join("mine"), &info, &["a.txt"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("notes.txt") && e.contains("mine"), "{e}");
        std::fs::write(base.join("file"), b"x").unwrap();
        let e = RunDir::begin(&base.join("file"), &info, &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a folder"), "{e}");
        for bad in [".", "/"] {
            assert!(RunDir::begin(Path::new(bad), &info, &[]).is_err(), "{bad}");
        }
        // An earlier run's folder from before the manifest: only names the command writes.
        std::fs::create_dir_all(base.join("old")).unwrap();
        std::fs::write(base.join("old/a.txt"), b"x").unwrap();
        std::fs::write(base.join("old/.a.txt.tmp12"), b"x").unwrap();
        RunDir::begin(&base.join("old"), &info, &["a.txt"])
            .unwrap()
            .finish()
            .unwrap();
        assert!(!base.join("old/a.txt").exists() && base.join("old").join(RUN_MANIFEST).exists());
        assert_eq!(std::fs::read(base.join("mine/notes.txt")).unwrap(), b"keep");
        let _ = std::fs::remove_dir_all(&base);
    }
}
