//! Resumable steps: each pipeline step records a stamp (`steps/<name>.json`) holding the hash of its
//! inputs. A rerun skips a step whose stamp matches and whose outputs exist, so an interrupted run
//! never redoes finished work, and a changed input redoes exactly the steps downstream of it.
//!
//! One file per step of the pipeline, each an `impl` of [`Run`](crate::run::Run): `data`,
//! `linear`, `train`, `cross_fit`, `calibrate`, `provenance`, `report`; [`run`](crate::run())
//! calls them in that order.

mod calibrate;
mod cross_fit;
mod data;
mod linear;
mod provenance;
mod report;
mod train;

use std::path::{Path, PathBuf};
use std::time::Instant;

use actorcast_scene::write_atomic;
use anyhow::Context;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// A finished step's record.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Stamp {
    /// Hash of the step's inputs (configuration and upstream stamps).
    pub key: String,
    /// Wall time the step took when it ran, seconds.
    pub seconds: f64,
}

/// Hashes any serializable value (its JSON form) with SHA-256, as lowercase hex.
pub fn key_of<T: Serialize>(value: &T) -> anyhow::Result<String> {
    let json = serde_json::to_vec(value).context("serializing a step's inputs for its cache key")?;
    let digest = Sha256::digest(&json);
    Ok(digest.iter().map(|b| format!("{b:02x}")).collect())
}

/// The step records of one run folder.
pub struct Steps {
    dir: PathBuf,
    /// `(step, seconds, ran)` in the order steps were visited.
    pub log: Vec<(String, f64, bool)>,
}

impl Steps {
    /// Records kept under `run_dir/steps/`.
    pub fn new(run_dir: &Path) -> Self {
        Self { dir: run_dir.join("steps"), log: Vec::new() }
    }

    fn stamp_path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.json"))
    }

    /// The stamp of `name` if it exists, parses, and matches `key`.
    pub fn fresh(&self, name: &str, key: &str) -> Option<Stamp> {
        let bytes = std::fs::read(self.stamp_path(name)).ok()?;
        let stamp: Stamp = serde_json::from_slice(&bytes).ok()?;
        (stamp.key == key).then_some(stamp)
    }

    /// Runs `work` unless the step is fresh and `outputs_ok()` says its outputs are still there; then
    /// stamps it. Returns whether the step ran.
    pub fn run(
        &mut self,
        name: &str,
        key: &str,
        outputs_ok: impl FnOnce() -> bool,
        work: impl FnOnce() -> anyhow::Result<()>,
    ) -> anyhow::Result<bool> {
        if let Some(stamp) = self.fresh(name, key)
            && outputs_ok()
        {
            eprintln!("[{name}] up to date (took {:.1} s when it ran), skipped", stamp.seconds);
            self.log.push((name.to_string(), stamp.seconds, false));
            return Ok(false);
        }
        eprintln!("[{name}] running");
        let t = Instant::now();
        work().with_context(|| format!("pipeline step `{name}`"))?;
        let seconds = t.elapsed().as_secs_f64();
        let stamp = Stamp { key: key.to_string(), seconds };
        write_atomic(&self.stamp_path(name), &serde_json::to_vec_pretty(&stamp)?)?;
        eprintln!("[{name}] done in {seconds:.1} s");
        self.log.push((name.to_string(), seconds, true));
        Ok(true)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn steps_skip_when_fresh_and_rerun_when_key_changes() {
        let dir = tempfile::tempdir().unwrap();
        let mut steps = Steps::new(dir.path());
        let mut runs = 0;
        let mut step = |steps: &mut Steps, key: &str, outputs_ok: bool| {
            steps
                .run(
                    "a",
                    key,
                    || outputs_ok,
                    || {
                        runs += 1;
                        Ok(())
                    },
                )
                .unwrap()
        };
        // Runs, is then skipped, runs again when its outputs are gone, and when its key changes.
        assert!(step(&mut steps, "k1", true));
        assert!(!step(&mut steps, "k1", true));
        assert!(step(&mut steps, "k1", false));
        assert!(step(&mut steps, "k2", true));
        assert_eq!(runs, 3);
    }

    #[test]
    fn failed_step_leaves_no_stamp() {
        let dir = tempfile::tempdir().unwrap();
        let mut steps = Steps::new(dir.path());
        assert!(steps.run("b", "k", || true, || anyhow::bail!("boom")).is_err());
        assert!(steps.fresh("b", "k").is_none());
    }

    #[test]
    fn keys_are_stable_and_distinct() {
        assert_eq!(key_of(&(1, "x")).unwrap(), key_of(&(1, "x")).unwrap());
        assert_ne!(key_of(&(1, "x")).unwrap(), key_of(&(2, "x")).unwrap());
    }
}
