//! Checkpoints: everything needed to continue a run exactly where it stopped.
//!
//! A checkpoint is a folder `checkpoints/episode-NNNNNNNN/` holding the policy (with A2C and
//! PPO its value head too), the optimizer's state and the run's counters. It is written under
//! a temporary name and renamed when complete, so a crash leaves either the whole checkpoint
//! or none of it. The action sampling and the
//! emulator are re-seeded every episode from the run's seed and the episode number, so the
//! counters are the random generators' state. A checkpoint found damaged on resume is set aside
//! as `damaged-episode-NNNNNNNN/`, out of the count of the last two kept.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use burn::tensor::backend::AutodiffBackend;
use burn::tensor::Device;
use model::PolicyWeights;
use serde::{Deserialize, Serialize};

use crate::files::{checksum, write_atomically};

const KEEP: usize = 2;
const PREFIX: &str = "episode-";
/// The prefix of a damaged checkpoint set aside: `damaged-episode-NNNNNNNN`.
pub const DAMAGED: &str = "damaged-";
/// The suffix of a checkpoint renamed aside while a new one of its episode is put in.
const REPLACED: &str = ".replaced";

/// The run's counters at a checkpoint.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// Episodes completed (and updates made).
    pub episodes: u64,
    /// Emulator frames of all those episodes.
    pub total_frames: u64,
    /// Training time so far, in seconds.
    pub elapsed_s: f64,
    /// A2C and PPO: updates made (REINFORCE's are its episodes, and this stays 0).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub updates: u64,
    /// A2C and PPO: where each emulator is in its episodes, to go on from exactly there.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub emulators: Vec<EmulatorState>,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// Where an emulator of A2C or PPO stands between two updates: its episode in progress is
/// replayed from its seed and these actions on resume.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EmulatorState {
    /// Episodes it has begun, the one in progress included.
    pub started: u64,
    /// The actions of the episode in progress so far.
    pub actions: Vec<u8>,
}

/// What a checkpoint holds beside the counters: a learner's parameters and optimizer state.
pub trait Checkpointed {
    type Backend: AutodiffBackend;
    /// Writes the learner's files into `dir`; returns their names.
    fn write_files(&self, dir: &Path) -> Result<Vec<&'static str>>;
    /// Reads back what [`Checkpointed::write_files`] wrote in `dir`, replacing its state.
    fn read_files(&mut self, dir: &Path, device: &Device<Self::Backend>) -> Result<()>;
    /// Saves the policy (as `<path>.mpk` with its config beside it): the run's model beside
    /// the checkpoints, and its snapshots.
    fn save_policy(&self, path: &Path) -> Result<()>;
    /// The policy's written-out weights, for the evaluations during training; `None` where
    /// there are none (the config refuses those evaluations).
    fn evaluation_policy(&self) -> Option<&PolicyWeights>;
}

/// The device of a learner's backend.
pub type DeviceOf<A> = Device<<A as Checkpointed>::Backend>;

/// The optimizer's state saved in the checkpoint `dir`, with its path.
pub(crate) fn read_optimizer_state(dir: &Path) -> Result<(PathBuf, Vec<u8>)> {
    let path = dir.join("optimizer.mpk");
    let bytes =
        std::fs::read(&path).with_context(|| format!("{} is unreadable", path.display()))?;
    Ok((path, bytes))
}

/// What `counters.json` holds: the counters and the CRC-32 of each file of the checkpoint.
#[derive(Debug, Serialize, Deserialize)]
struct Manifest {
    counters: Counters,
    checksums: Vec<(String, u32)>,
}

/// The files of a checkpoint of a network saved whole (the policy alone, or the convolutional
/// network), beside its counters.
pub(crate) const CHECKPOINT_FILES: [&str; 3] = ["model.mpk", "model.json", "optimizer.mpk"];

fn checkpoint_dirs(root: &Path) -> Vec<(u64, PathBuf)> {
    let mut found: Vec<(u64, PathBuf)> = std::fs::read_dir(root)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|entry| {
            let name = entry.file_name().into_string().ok()?;
            let episode = name.strip_prefix(PREFIX)?.parse().ok()?;
            Some((episode, entry.path()))
        })
        .collect();
    found.sort();
    found
}

/// Writes a checkpoint of `agent` and `counters` under `root`, then drops all but the last two
/// (damaged ones set aside by [`load_latest`] are not among them).
pub fn save<A: Checkpointed>(root: &Path, agent: &A, counters: &Counters) -> Result<PathBuf> {
    std::fs::create_dir_all(root)
        .with_context(|| format!("could not create {}", root.display()))?;
    let name = format!("{PREFIX}{:08}", counters.episodes);
    let partial = root.join(format!(".{name}.partial"));
    let done = root.join(&name);
    if partial.exists() {
        std::fs::remove_dir_all(&partial)?;
    }
    std::fs::create_dir(&partial)
        .with_context(|| format!("could not create {}", partial.display()))?;
    let files = agent.write_files(&partial)?;
    // The manifest goes last: a checkpoint is complete when it is there.
    let checksums = files
        .iter()
        .map(|f| Ok((f.to_string(), checksum(&partial.join(f))?)))
        .collect::<Result<Vec<_>>>()?;
    let manifest = Manifest {
        counters: counters.clone(),
        checksums,
    };
    write_atomically(
        &partial.join("counters.json"),
        serde_json::to_string_pretty(&manifest)?.as_bytes(),
    )?;
    sync_dir(&partial);
    put_in_place(root, &partial, &done)?;
    let all = checkpoint_dirs(root);
    for (_, old) in all.iter().take(all.len().saturating_sub(KEEP)) {
        let _ = std::fs::remove_dir_all(old);
    }
    Ok(done)
}

/// The name a checkpoint of the same episode as a new one is kept under while the new one is
/// renamed in (a run resumed and checkpointed at the episode it had reached).
fn replaced_name(name: &str) -> String {
    format!(".{name}{REPLACED}")
}

/// Renames the complete checkpoint `partial` to `done`. One already there is renamed aside
/// first and deleted only once the new one is in, so that a crash at any moment leaves one of
/// the two under `done`'s name, or aside, where [`recover_replaced`] puts it back.
fn put_in_place(root: &Path, partial: &Path, done: &Path) -> Result<()> {
    let name = done
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default();
    let aside = root.join(replaced_name(name));
    if done.exists() {
        if aside.exists() {
            std::fs::remove_dir_all(&aside)?;
        }
        std::fs::rename(done, &aside)
            .with_context(|| format!("could not rename {} aside", done.display()))?;
    }
    std::fs::rename(partial, done)
        .with_context(|| format!("could not write {}", done.display()))?;
    sync_dir(root);
    // Best effort: one left behind is deleted when the run resumes.
    let _ = std::fs::remove_dir_all(&aside);
    Ok(())
}

/// After a crash inside [`put_in_place`]: a checkpoint renamed aside whose replacement never
/// came in goes back under its name; one whose replacement is in is deleted.
fn recover_replaced(root: &Path) -> Result<()> {
    let found: Vec<String> = std::fs::read_dir(root)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|entry| entry.file_name().into_string().ok())
        .collect();
    for aside in &found {
        let Some(name) = aside
            .strip_prefix('.')
            .and_then(|n| n.strip_suffix(REPLACED))
            .filter(|n| n.starts_with(PREFIX))
        else {
            continue;
        };
        let (aside, done) = (root.join(aside), root.join(name));
        if done.exists() {
            std::fs::remove_dir_all(&aside)
        } else {
            std::fs::rename(&aside, &done)
        }
        .with_context(|| format!("could not recover {}", aside.display()))?;
    }
    sync_dir(root);
    Ok(())
}

fn sync_dir(dir: &Path) {
    // Best effort: makes the renames durable on filesystems that need it.
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Loads the newest checkpoint under `root` that reads back whole into `agent` (whose sizes
/// it must have), and returns its counters; `None` when there is no checkpoint. A damaged
/// newest checkpoint is set aside (renamed `damaged-episode-NNNNNNNN`), reported on stderr
/// with its new name, and the one before it used. When none reads back, all are left in place.
pub fn load_latest<A: Checkpointed>(
    root: &Path,
    agent: &mut A,
    device: &DeviceOf<A>,
) -> Result<Option<Counters>> {
    recover_replaced(root)?;
    let dirs = checkpoint_dirs(root);
    if dirs.is_empty() {
        return Ok(None);
    }
    let mut failures: Vec<(u64, &Path, String)> = Vec::new();
    for (episode, dir) in dirs.iter().rev() {
        match load(dir, agent, device) {
            Ok(counters) => {
                // Set aside, a damaged checkpoint is kept for a look but no longer counts as one
                // of the last two: pruning would otherwise keep it and delete a good one.
                for (episode, damaged, failure) in &failures {
                    let aside = set_aside(root, damaged, *episode)?;
                    eprintln!(
                        "warning: {failure}; set aside as {}; resuming from {} instead",
                        aside.display(),
                        dir.display()
                    );
                }
                return Ok(Some(counters));
            }
            Err(err) => failures.push((*episode, dir.as_path(), format!("{err:#}"))),
        }
    }
    // None is set aside here: with no good checkpoint to go on from, the run is left as it is.
    let failures: Vec<&str> = failures.iter().map(|(_, _, f)| f.as_str()).collect();
    bail!(
        "no checkpoint under {} could be read:\n  {}\nstart over with --force",
        root.display(),
        failures.join("\n  ")
    )
}

/// Renames the damaged checkpoint `dir`, of `episode`, to `damaged-episode-NNNNNNNN` (with a
/// suffix if that name is taken) beside it, where [`checkpoint_dirs`] does not see it; returns
/// the new path.
fn set_aside(root: &Path, dir: &Path, episode: u64) -> Result<PathBuf> {
    let name = format!("{DAMAGED}{PREFIX}{episode:08}");
    let mut aside = root.join(&name);
    let mut n = 1;
    while aside.symlink_metadata().is_ok() {
        n += 1;
        aside = root.join(format!("{name}-{n}"));
    }
    std::fs::rename(dir, &aside).with_context(|| {
        format!(
            "{} is damaged and could not be set aside as {}",
            dir.display(),
            aside.display()
        )
    })?;
    sync_dir(root);
    Ok(aside)
}

fn load<A: Checkpointed>(dir: &Path, agent: &mut A, device: &DeviceOf<A>) -> Result<Counters> {
    let counters_path = dir.join("counters.json");
    // Checkpoints of earlier versions hold the bare counters, without checksums.
    let manifest: Manifest = std::fs::read_to_string(&counters_path)
        .map_err(anyhow::Error::from)
        .and_then(|s| {
            serde_json::from_str(&s).or_else(|e| {
                serde_json::from_str::<Counters>(&s)
                    .map(|counters| Manifest {
                        counters,
                        checksums: Vec::new(),
                    })
                    .map_err(|_| e.into())
            })
        })
        .with_context(|| format!("{} is unreadable", counters_path.display()))?;
    for (file, expected) in &manifest.checksums {
        let path = dir.join(file);
        if checksum(&path)? != *expected {
            bail!(
                "{} is damaged (its checksum does not match)",
                path.display()
            );
        }
    }
    agent.read_files(dir, device)?;
    Ok(manifest.counters)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checkpoint_set_aside_takes_a_free_name_out_of_the_count() {
        let root = tempfile::tempdir().unwrap();
        let root = root.path();
        for (i, expected) in ["damaged-episode-00000012", "damaged-episode-00000012-2"]
            .iter()
            .enumerate()
        {
            let dir = root.join("episode-00000012");
            std::fs::create_dir(&dir).unwrap();
            std::fs::write(dir.join("model.mpk"), [i as u8]).unwrap();
            let aside = set_aside(root, &dir, 12).unwrap();
            assert_eq!(aside, root.join(expected));
            assert_eq!(std::fs::read(aside.join("model.mpk")).unwrap(), [i as u8]);
            assert!(checkpoint_dirs(root).is_empty());
        }
    }

    /// A folder standing for a checkpoint: one file saying which it is.
    fn fake_checkpoint(dir: &Path, which: &str) {
        std::fs::create_dir(dir).unwrap();
        std::fs::write(dir.join("which"), which).unwrap();
    }

    fn which(dir: &Path) -> String {
        std::fs::read_to_string(dir.join("which")).unwrap()
    }

    #[test]
    fn a_checkpoint_of_the_same_episode_is_replaced_with_one_always_there() {
        let root = tempfile::tempdir().unwrap();
        let root = root.path();
        let (partial, done) = (
            root.join(".episode-00000012.partial"),
            root.join("episode-00000012"),
        );
        fake_checkpoint(&done, "old");
        fake_checkpoint(&partial, "new");
        put_in_place(root, &partial, &done).unwrap();
        assert_eq!(which(&done), "new");
        let names: Vec<_> = std::fs::read_dir(root)
            .unwrap()
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(names, ["episode-00000012"]);

        // A crash after the old one went aside, before the new one came in: the old one is
        // found again, where deleting it first would have left no checkpoint of episode 12.
        let aside = root.join(replaced_name("episode-00000012"));
        std::fs::rename(&done, &aside).unwrap();
        fake_checkpoint(&partial, "newer");
        recover_replaced(root).unwrap();
        assert_eq!(checkpoint_dirs(root), vec![(12, done.clone())]);
        assert_eq!(which(&done), "new");

        // A crash after the new one came in, before the old one was deleted: the new one stays.
        put_in_place(root, &partial, &done).unwrap();
        fake_checkpoint(&aside, "older");
        recover_replaced(root).unwrap();
        assert_eq!(which(&done), "newer");
        assert!(!aside.exists());
    }
}
