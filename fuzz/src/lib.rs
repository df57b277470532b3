//! Helpers of the fuzz targets: the readers take paths, so each input becomes a file.

use std::path::PathBuf;

/// Writes `data` to this process's scratch file with extension `ext` (on tmpfs where there is
/// one) and returns its path.
pub fn as_file(data: &[u8], ext: &str) -> PathBuf {
    let base = if std::path::Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("visor-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    let p = dir.join(format!("input.{ext}"));
    std::fs::write(&p, data).expect("scratch file");
    p
}

/// The property every reader keeps: an error names the file it came from.
pub fn names_file(err: &impl std::fmt::Display, path: &std::path::Path) {
    let msg = err.to_string();
    let name = path.file_name().unwrap().to_string_lossy();
    assert!(msg.contains(&*name), "error does not name {name}: {msg}");
}
