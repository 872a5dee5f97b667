//! Where scenarios come from, for every command that reads datasets (`cargo xtask import`, the
//! pipeline's and `cargo xtask evaluate`'s `--data`): files and folders of any supported format,
//! formats mixed, found by name ([`list_sources`]), and streamed into actorcast logs one scenario at
//! a time ([`Importer`]), each bad scenario a named error and the good ones kept.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use rayon::iter::{ParallelBridge, ParallelIterator};
use serde::{Deserialize, Serialize};

use crate::LogError;
use crate::tfrecord::{RecordError, TfRecordReader};

/// A dataset format (on the command line: `womd`, `av2`, `mcap`; see [`Format::id`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Format {
    /// Waymo Open Motion `Scenario` TFRecords (`*.tfrecord*`, any number of scenarios per file).
    Womd,
    /// Argoverse 2 motion-forecasting scenario folders (`scenario_*.parquet` + map JSON).
    Av2,
    /// actorcast MCAP logs (`*.mcap`), one scenario each.
    Mcap,
}

impl Format {
    /// Every format.
    pub const ALL: [Format; 3] = [Format::Womd, Format::Av2, Format::Mcap];

    /// The stable lowercase id (`womd`, `av2`, `mcap`).
    pub fn id(self) -> &'static str {
        match self {
            Format::Womd => "womd",
            Format::Av2 => "av2",
            Format::Mcap => "mcap",
        }
    }

    /// The format a file's name says, if any: `*.tfrecord*` (WOMD shards are named
    /// `….tfrecord-00000-of-00150`) or `*.mcap`. AV2 scenarios are folders ([`is_av2_scenario`]).
    pub fn of_file(path: &Path) -> Option<Format> {
        let name = path.file_name()?.to_string_lossy();
        if name.contains(".tfrecord") {
            Some(Format::Womd)
        } else if name.ends_with(".mcap") {
            Some(Format::Mcap)
        } else {
            None
        }
    }
}

impl std::str::FromStr for Format {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|f| f.id() == s).ok_or_else(|| format!("unknown data format `{s}` (expected womd, av2 or mcap)"))
    }
}

/// One input: a WOMD shard, an AV2 scenario folder or an MCAP log.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Source {
    /// The file or folder.
    pub path: PathBuf,
    /// Its format.
    pub format: Format,
}

/// Whether `dir` is an Argoverse 2 scenario folder (holds a `scenario_*.parquet`).
pub fn is_av2_scenario(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries.flatten().any(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.starts_with("scenario_") && n.ends_with(".parquet")
        })
    })
}

/// How deep [`list_sources`] looks into folders.
pub const MAX_DEPTH: usize = 4;

/// Every input to read, sorted, with its format: files by name (or `forced`), folders searched
/// [`MAX_DEPTH`] levels deep for WOMD shards, MCAP logs and AV2 scenario folders. Files of no known
/// format inside a folder (READMEs, checksums) are passed over; a named file of no known format, a
/// missing input and a folder with no input are errors naming the path.
pub fn list_sources(inputs: &[PathBuf], forced: Option<Format>) -> Result<Vec<Source>, LogError> {
    fn walk(dir: &Path, depth: usize, forced: Option<Format>, out: &mut Vec<Source>) -> Result<(), LogError> {
        if is_av2_scenario(dir) {
            if forced.is_none_or(|f| f == Format::Av2) {
                out.push(Source { path: dir.to_path_buf(), format: Format::Av2 });
            }
            return Ok(());
        }
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .and_then(|rd| rd.map(|e| e.map(|e| e.path())).collect::<Result<_, _>>())
            .map_err(|e| LogError::io(dir, e))?;
        entries.sort();
        for p in entries {
            if p.is_dir() {
                if depth < MAX_DEPTH {
                    walk(&p, depth + 1, forced, out)?;
                }
            } else if let Some(f) = Format::of_file(&p)
                && forced.is_none_or(|g| g == f)
            {
                out.push(Source { path: p, format: f });
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    for input in inputs {
        let meta = std::fs::metadata(input).map_err(|e| LogError::io(input, e))?;
        if meta.is_dir() {
            let before = out.len();
            walk(input, 0, forced, &mut out)?;
            if out.len() == before {
                let what = forced
                    .map(|f| format!("{f:?}"))
                    .unwrap_or_else(|| "WOMD (*.tfrecord*), MCAP (*.mcap) or AV2 (scenario_*.parquet folder)".into());
                return Err(LogError::invalid(input, "folder", "inputs", format!("no {what} inputs found")));
            }
        } else {
            match (forced, Format::of_file(input)) {
                (Some(f), _) | (None, Some(f)) => out.push(Source { path: input.clone(), format: f }),
                (None, None) => {
                    return Err(LogError::invalid(
                        input,
                        "file name",
                        "format",
                        "cannot tell its format from the name; name it with --format",
                    ));
                }
            }
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

/// File name of a scenario's log: its id with anything but `[A-Za-z0-9_.-]` replaced by `_`, `.mcap`.
pub fn log_file_name(id: &str) -> String {
    let stem: String = id.chars().map(|c| if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') { c } else { '_' }).collect();
    format!("{stem}.mcap")
}

/// What became of one scenario of a source.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// Written as this log file name (inside the importer's folder).
    Written(String),
    /// Not written: an earlier scenario had the same id (the message names both sources).
    Duplicate(String),
    /// Not written: it could not be read (the message names file, record and field).
    Bad(String),
}

/// Writes scenarios as actorcast logs `<folder>/<id>.mcap` ([`log_file_name`]), each as soon as it
/// is decoded; one id is written once across all the sources it is given.
pub struct Importer {
    folder: PathBuf,
    claimed: Mutex<HashMap<String, PathBuf>>,
}

impl Importer {
    /// An importer into `folder` (created if missing).
    pub fn new(folder: &Path) -> Result<Self, LogError> {
        std::fs::create_dir_all(folder).map_err(|e| LogError::io(folder, e))?;
        Ok(Self { folder: folder.to_path_buf(), claimed: Mutex::new(HashMap::new()) })
    }

    /// Streams one source into the folder: a WOMD shard record by record, decoded on rayon's pool as
    /// threads become free (each scene written and dropped on its thread, so a shard of any size
    /// needs memory for a few scenarios only), an AV2 folder or MCAP log as one scenario. Returns
    /// one outcome per scenario in record order; an error only when a log cannot be written.
    pub fn import(&self, src: &Source) -> Result<Vec<Outcome>, LogError> {
        match src.format {
            Format::Womd => {
                let reader = match TfRecordReader::open(&src.path) {
                    Ok(r) => r,
                    Err(e) => return Ok(vec![Outcome::Bad(e.to_string())]),
                };
                let mut out: Vec<(usize, Outcome)> = reader
                    .par_bridge()
                    .map(|(index, rec)| {
                        let scene = match rec {
                            Ok(payload) => crate::womd::decode_scenario(&payload, &src.path, index).map(|i| i.scene),
                            Err(RecordError::Fatal(e) | RecordError::Skip(e)) => Err(e),
                        };
                        self.keep(&src.path, scene).map(|o| (index, o))
                    })
                    .collect::<Result<_, _>>()?;
                out.sort_by_key(|(i, _)| *i);
                Ok(out.into_iter().map(|(_, o)| o).collect())
            }
            Format::Av2 => Ok(vec![self.keep(&src.path, crate::av2::read_scenario(&src.path))?]),
            Format::Mcap => Ok(vec![self.keep(&src.path, crate::read_scene(&src.path))?]),
        }
    }

    /// Writes one decoded scenario unless an earlier one had its id.
    fn keep(&self, source: &Path, scene: Result<actorcast_scene::Scene, LogError>) -> Result<Outcome, LogError> {
        let scene = match scene {
            Ok(s) => s,
            Err(e) => return Ok(Outcome::Bad(e.to_string())),
        };
        let name = log_file_name(&scene.id);
        {
            let mut c = self.claimed.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            if let Some(first) = c.get(&name) {
                return Ok(Outcome::Duplicate(format!(
                    "scenario {} of {} has the id of one imported from {}: kept that one",
                    scene.id,
                    source.display(),
                    first.display()
                )));
            }
            c.insert(name.clone(), source.to_path_buf());
        }
        crate::write_scene(&self.folder.join(&name), &scene, &[])?;
        Ok(Outcome::Written(name))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn folders_are_walked_and_bad_inputs_named() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir_all(d.join("a/av2")).unwrap();
        std::fs::write(d.join("a/av2/scenario_x.parquet"), b"").unwrap();
        std::fs::write(d.join("a/s.tfrecord-00000-of-00002"), b"").unwrap();
        std::fs::write(d.join("a/README.md"), b"").unwrap();
        std::fs::write(d.join("b.mcap"), b"").unwrap();
        let got = list_sources(&[d.join("a"), d.join("b.mcap"), d.join("a")], None).unwrap();
        let want = vec![
            Source { path: d.join("a/av2"), format: Format::Av2 },
            Source { path: d.join("a/s.tfrecord-00000-of-00002"), format: Format::Womd },
            Source { path: d.join("b.mcap"), format: Format::Mcap },
        ];
        assert_eq!(got, want);
        let womd_only = list_sources(&[d.join("a")], Some(Format::Womd)).unwrap();
        assert_eq!(womd_only, want[1..2]);
        let e = list_sources(&[d.join("a/README.md")], None).unwrap_err().to_string();
        assert!(e.contains("README.md") && e.contains("--format"), "{e}");
        std::fs::create_dir_all(d.join("empty")).unwrap();
        let e = list_sources(&[d.join("empty")], None).unwrap_err().to_string();
        assert!(e.contains("empty") && e.contains("no WOMD"), "{e}");
        let e = list_sources(&[d.join("missing")], None).unwrap_err().to_string();
        assert!(e.contains("missing"), "{e}");
        assert_eq!(log_file_name("a/b c"), "a_b_c.mcap");
        for f in Format::ALL {
            assert_eq!(f.id().parse::<Format>(), Ok(f));
        }
    }
}
