use std::path::Path;

use crate::error::MetricsError;

/// Writes `bytes` to `path` atomically ([`actorcast_scene::write_atomic`]: a temporary file in the
/// same directory, synced, then renamed over `path`). Errors name the file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), MetricsError> {
    actorcast_scene::write_atomic(path, bytes).map_err(|source| MetricsError::Io { path: path.to_path_buf(), source })
}
