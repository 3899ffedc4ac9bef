//! File-system helpers.

use std::io::Write;
use std::path::Path;

use crate::core::error::{Error, Result};

/// The folder `path` is in (`.` for a bare name).
pub(crate) fn parent_dir(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// Writes `bytes` to `path` atomically: a temporary file beside it (`.NAME.PID.tmp`), flushed to disk, then
/// renamed over it, and the folder flushed. A crash or kill never leaves a half-written file at `path`: it holds
/// the old bytes or the new ones. Temporary files that killed writers of the same `path` left behind (their
/// process is gone) are removed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = parent_dir(path);
    let name = path
        .file_name()
        .ok_or_else(|| Error::Input(format!("{} is not a file path", path.display())))?
        .to_string_lossy()
        .into_owned();
    let tmp = dir.join(temp_name(&name, std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        sync_dir(dir)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    remove_stale_temps(dir, &name);
    Ok(())
}

/// The temporary file name [`write_atomic`] uses for `name` in process `pid`.
fn temp_name(name: &str, pid: u32) -> String {
    format!(".{name}.{pid}.tmp")
}

/// Flushes a folder's entries (the rename) to disk, where the platform can.
fn sync_dir(dir: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    std::fs::File::open(dir)?.sync_all()?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Removes `dir/.NAME.PID.tmp` files whose process no longer runs (a writer killed mid-write). Only where the
/// running processes can be seen (`/proc`); elsewhere they are left alone, as are those of live processes (a
/// concurrent writer's).
fn remove_stale_temps(dir: &Path, name: &str) {
    let proc_root = Path::new("/proc");
    if !proc_root.join("self").exists() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let prefix = format!(".{name}.");
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        let Some(pid) = file
            .strip_prefix(&prefix)
            .and_then(|rest| rest.strip_suffix(".tmp"))
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !proc_root.join(pid.to_string()).exists() {
            match std::fs::remove_file(entry.path()) {
                Ok(()) => tracing::info!(
                    "removed {} (left by a killed write)",
                    entry.path().display()
                ),
                Err(e) => tracing::warn!("cannot remove {}: {e}", entry.path().display()),
            }
        }
    }
}

/// SHA-256 of a file, lower-case hex.
pub fn sha256_file(path: &Path) -> Result<String> {
    use sha2::{Digest, Sha256};
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let digest = Sha256::digest(&bytes);
    Ok(digest.iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_atomic_replaces_and_clears_temps_of_dead_writers() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.lernr");
        std::fs::write(&path, b"old").unwrap();
        // A writer killed mid-write (no such process: above any pid_max) and a live one (this process's parent
        // stands in for a concurrent writer).
        let dead = dir.path().join(temp_name("map.lernr", 4_000_000_000));
        let live_pid = std::os::unix::process::parent_id();
        let live = dir.path().join(temp_name("map.lernr", live_pid));
        let other = dir.path().join(temp_name("other.lernr", 4_000_000_000));
        for p in [&dead, &live, &other] {
            std::fs::write(p, b"half").unwrap();
        }
        write_atomic(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        assert!(!dead.exists(), "a dead writer's temporary file is removed");
        assert!(live.exists(), "a live writer's temporary file is left");
        assert!(other.exists(), "another file's temporary files are left");
        assert!(!dir
            .path()
            .join(temp_name("map.lernr", std::process::id()))
            .exists());
    }
}
