//! File-system helpers shared by every writer of user data.

use std::io::Write;
use std::path::Path;

use crate::error::{Error, Result};

/// Writes `bytes` to `path` atomically: a temporary file beside it, fsync, rename.
///
/// A crash or a full disk mid-write leaves the previous file intact, which is what lets training
/// keep "the last good checkpoint".
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    atomic_write_with(path, |f| f.write_all(bytes))
}

/// [`atomic_write`] of what `write` writes into the temporary file: a large file streams to
/// disk instead of first being built whole in memory.
pub fn atomic_write_with(
    path: &Path,
    write: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>,
) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| Error::bad_file(path, "not a file path"))?;
    let tmp = dir.join(format!(
        ".{}.tmp{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        // Users name files in folders that do not exist yet (`--out data/puma560.visor`).
        std::fs::create_dir_all(dir)?;
        let mut f = std::fs::File::create(&tmp)?;
        write(&mut f)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        remove_orphans(dir, &name.to_string_lossy());
        Ok(())
    })();
    result.map_err(|e: std::io::Error| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// Removes the temporary files of earlier writers of the same file that were killed mid-write
/// (`kill -9` leaves `.NAME.tmpPID` behind). Only where the writer's process is gone, which
/// only Linux tells cheaply (`/proc`); elsewhere they stay.
fn remove_orphans(dir: &Path, name: &str) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let prefix = format!(".{name}.tmp");
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let file = e.file_name();
        let Some(pid) = file
            .to_str()
            .and_then(|f| f.strip_prefix(&prefix))
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Reads a settings file as TOML (`.toml`) or JSON (anything else) into `T`; errors name the
/// file, `what` it should hold and the format's own message.
pub fn read_settings<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let is_toml = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("toml"));
    if is_toml {
        toml::from_str(&text)
            .map_err(|e| Error::bad_file(path, format!("invalid {what} TOML: {e}")))
    } else {
        serde_json::from_str(&text)
            .map_err(|e| Error::bad_file(path, format!("invalid {what} JSON: {e}")))
    }
}
