//! File output that is never half-written: write to a temporary file beside the target, then
//! rename it into place.

use crate::error::{Error, Result};
use serde::Serialize;
use std::path::Path;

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
}
