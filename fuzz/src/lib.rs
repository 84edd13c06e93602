//! What the fuzz targets share: the readers that take a path get the input
//! through a file in a per-process scratch folder (on tmpfs where there is one).

use std::path::PathBuf;

/// Writes `bytes` to `name` in this process's scratch folder and returns the path.
pub fn scratch_file(name: &str, bytes: &[u8]) -> PathBuf {
    let base = if std::path::Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { std::env::temp_dir() };
    let dir = base.join(format!("ttt-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch folder");
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("scratch file");
    path
}
