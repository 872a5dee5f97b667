//! The workspace's one atomic file write.

use std::io::Write;
use std::path::{Path, PathBuf};

/// A failed [`write_atomic`]: the file it was writing and why. Each crate's error type converts
/// from it (`?`), so every message names the file.
#[derive(Debug, thiserror::Error)]
#[error("{}: writing atomically: {source}", path.display())]
pub struct WriteError {
    /// The file being written.
    pub path: PathBuf,
    /// The underlying error.
    #[source]
    pub source: std::io::Error,
}

/// Writes `bytes` to `path` atomically, with one durability policy for every file the workspace
/// writes: the parent folder is created if missing, then a uniquely named temporary file in it
/// (`tempfile`) is written, flushed and `fsync`ed, and renamed over `path` (`persist`), so a reader
/// sees the old file or the whole new one, never half of it, and a crash leaves no half-written
/// `path`. The temporary file is removed on every error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    write(path, bytes).map_err(|source| WriteError { path: path.to_path_buf(), source })
}

fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if path.file_name().is_none() {
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, "the path names no file"));
    }
    std::fs::create_dir_all(dir)?;
    let mut tmp = tempfile::Builder::new().prefix(".tmp-").tempfile_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_file_whole_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.json");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        // A missing folder is created.
        write_atomic(&dir.path().join("new/a.json"), b"x").unwrap();
        assert_eq!(std::fs::read(dir.path().join("new/a.json")).unwrap(), b"x");
        assert_eq!(std::fs::read_dir(dir.path().join("new")).unwrap().count(), 1);
        // A path without a file name, or under a file, is an error naming the path.
        let e = write_atomic(Path::new("/"), b"x").unwrap_err().to_string();
        assert!(e.starts_with("/: writing atomically:"), "{e}");
        let e = write_atomic(&p.join("b.json"), b"x").unwrap_err().to_string();
        assert!(e.contains("a.json/b.json: writing atomically"), "{e}");
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
    }
}
