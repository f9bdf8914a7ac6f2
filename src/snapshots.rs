//! Copies of the policy kept at fixed training times (`snapshot_every_minutes`), so that runs
//! of different algorithms or seeds can be evaluated at the same minute of training:
//! `snapshots/minute-NNNN/` holds `model.mpk`, `model.json` and `snapshot.json` (the run's
//! episodes, frames and training time when it was taken).
//!
//! A snapshot is taken at the first episode end (REINFORCE) or update (A2C, PPO) at or past
//! each mark (of marks closer than that, the latest). `snapshot.json` is written last, so a folder without it is incomplete and is not
//! read; a resumed run that passes a mark again replaces that mark's snapshot with its own.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::checkpoint::Counters;
use crate::files::write_atomically;
use crate::run_dir::MODEL_STEM;

/// The folder of a run's snapshots.
pub const SNAPSHOTS_DIR: &str = "snapshots";
/// What a snapshot folder records of the run when it was taken.
const SNAPSHOT_FILE: &str = "snapshot.json";

/// Where the run stood when a snapshot was taken.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SnapshotInfo {
    /// The training-time mark, in minutes.
    pub minute: f64,
    /// Episodes completed.
    pub episodes: u64,
    /// Emulator frames of those episodes.
    pub total_frames: u64,
    /// Training time, in seconds (at or just past the mark).
    pub elapsed_s: f64,
}

/// A snapshot found in a run directory.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Its folder, from which `Policy::load` reads the model.
    pub dir: PathBuf,
    pub info: SnapshotInfo,
}

/// Takes the snapshots of a training run as its training time passes the marks.
#[derive(Debug)]
pub struct SnapshotTaker {
    every_minutes: Option<f64>,
    /// The index of the next mark (1: the first).
    next: u64,
}

impl SnapshotTaker {
    /// For a run that has trained `elapsed_s` seconds: the next mark is the first one after it.
    pub fn new(every_minutes: Option<f64>, elapsed_s: f64) -> Self {
        let next = every_minutes.map_or(1, |every| (elapsed_s / (every * 60.0)).floor() as u64 + 1);
        Self {
            every_minutes,
            next,
        }
    }

    /// Saves the policy (by `save_policy(path)`) as the snapshot of the latest mark that `counters.elapsed_s` has
    /// passed, if it is one not taken yet. An update that passes several marks at once (marks
    /// closer than an update) takes only the latest: one save per update at most.
    pub fn take_due(
        &mut self,
        root: &Path,
        counters: &Counters,
        save_policy: impl FnOnce(&Path) -> Result<()>,
    ) -> Result<()> {
        let Some(every) = self.every_minutes else {
            return Ok(());
        };
        let passed = (counters.elapsed_s / (every * 60.0)).floor() as u64;
        if passed < self.next {
            return Ok(());
        }
        // Rounded to a microminute, so that the third mark of 0.1 is called 0.3.
        let minute = (passed as f64 * every * 1e6).round() / 1e6;
        save(root, save_policy, minute, counters)?;
        self.next = passed + 1;
        Ok(())
    }
}

/// `minute-10`, `minute-0.5`: the mark as it was given.
fn folder(root: &Path, minute: f64) -> PathBuf {
    root.join(format!("minute-{minute}"))
}

fn save(
    root: &Path,
    save_policy: impl FnOnce(&Path) -> Result<()>,
    minute: f64,
    counters: &Counters,
) -> Result<()> {
    let dir = folder(root, minute);
    std::fs::create_dir_all(&dir).with_context(|| format!("could not create {}", dir.display()))?;
    // Marked incomplete until the model is written.
    let info_path = dir.join(SNAPSHOT_FILE);
    if info_path.exists() {
        std::fs::remove_file(&info_path)
            .with_context(|| format!("could not replace {}", info_path.display()))?;
    }
    save_policy(&dir.join(MODEL_STEM))?;
    let info = SnapshotInfo {
        minute,
        episodes: counters.episodes,
        total_frames: counters.total_frames,
        elapsed_s: counters.elapsed_s,
    };
    write_atomically(&info_path, serde_json::to_string_pretty(&info)?.as_bytes())
}

/// The complete snapshots in a run's `root` snapshots folder, in the order of their marks
/// (none if the folder does not exist).
pub fn find(root: &Path) -> Result<Vec<Snapshot>> {
    let entries = match std::fs::read_dir(root) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("could not read {}", root.display())),
    };
    let mut found = Vec::new();
    for entry in entries.flatten() {
        let dir = entry.path();
        let Ok(text) = std::fs::read_to_string(dir.join(SNAPSHOT_FILE)) else {
            continue;
        };
        let info: SnapshotInfo = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a snapshot's record", dir.display()))?;
        found.push(Snapshot { dir, info });
    }
    found.sort_by(|a, b| a.info.minute.total_cmp(&b.info.minute));
    Ok(found)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::NdArray;
    use model::{Policy, PolicyConfig};

    fn counters(elapsed_s: f64) -> Counters {
        Counters {
            episodes: (elapsed_s / 10.0) as u64,
            total_frames: (elapsed_s * 1000.0) as u64,
            elapsed_s,
            ..Counters::default()
        }
    }

    fn policy(path: &Path) -> Result<()> {
        PolicyConfig::new()
            .with_input_size(8)
            .with_hidden_size(3)
            .with_num_actions(2)
            .init::<NdArray>(0, &Default::default())
            .save(path)?;
        Ok(())
    }

    #[test]
    fn a_snapshot_is_taken_at_the_first_update_past_each_mark() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join(SNAPSHOTS_DIR);
        let mut taker = SnapshotTaker::new(Some(10.0), 0.0);
        for elapsed in [300.0, 599.9, 600.2, 900.0, 1250.0, 1801.0] {
            taker.take_due(&root, &counters(elapsed), policy).unwrap();
        }
        let found = find(&root).unwrap();
        let marks: Vec<(f64, f64)> = found
            .iter()
            .map(|s| (s.info.minute, s.info.elapsed_s))
            .collect();
        assert_eq!(marks, [(10.0, 600.2), (20.0, 1250.0), (30.0, 1801.0)]);
        assert!(found[0].dir.ends_with("minute-10"));
        assert_eq!(found[0].info.episodes, 60);
        Policy::<NdArray>::load(&found[2].dir, &Default::default()).unwrap();
    }

    #[test]
    fn an_update_past_several_marks_takes_the_latest_and_a_resumed_run_starts_after_its_time() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join(SNAPSHOTS_DIR);
        let mut taker = SnapshotTaker::new(Some(0.1), 0.0);
        for elapsed in [5.0, 7.0, 19.0, 20.0] {
            taker.take_due(&root, &counters(elapsed), policy).unwrap();
        }
        let found = find(&root).unwrap();
        let minutes: Vec<f64> = found.iter().map(|s| s.info.minute).collect();
        // 6 s, 12 s and 18 s passed; 12 s and 18 s at once, by the update at 19 s.
        assert_eq!(minutes, [0.1, 0.3]);
        assert!(found[1].dir.ends_with("minute-0.3"));
        assert_eq!(found[1].info.elapsed_s, 19.0);

        let resumed = SnapshotTaker::new(Some(10.0), 1250.0);
        assert_eq!(resumed.next, 3);
        let mut none = SnapshotTaker::new(None, 0.0);
        none.take_due(&dir.path().join("other"), &counters(9999.0), policy)
            .unwrap();
        assert!(find(&dir.path().join("other")).unwrap().is_empty());
    }

    #[test]
    fn a_snapshot_without_its_record_is_not_read() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join(SNAPSHOTS_DIR);
        let mut taker = SnapshotTaker::new(Some(1.0), 0.0);
        taker.take_due(&root, &counters(61.0), policy).unwrap();
        std::fs::remove_file(folder(&root, 1.0).join(SNAPSHOT_FILE)).unwrap();
        assert!(find(&root).unwrap().is_empty());
    }
}
