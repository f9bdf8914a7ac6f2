//! A run directory: the files a training run writes there, the lock a training process
//! holds on it, and what starting, resuming or restarting a run does to it.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::checkpoint::{self, Checkpointed, Counters, DeviceOf};
use crate::config::TrainingConfig;
use crate::files::{write_atomically, RunLock};
use crate::metrics::{CsvLog, EvaluationRecord, MetricsWriter};
use crate::snapshots::SNAPSHOTS_DIR;

/// File names inside a run directory.
pub const CONFIG_FILE: &str = "config.json";
pub const METRICS_FILE: &str = "metrics.csv";
pub const CHECKPOINTS_DIR: &str = "checkpoints";
pub const EVALUATIONS_FILE: &str = "evaluations.csv";
/// A2C and PPO: one row per update.
pub const UPDATES_FILE: &str = "updates.csv";
/// The latest trained policy (`model.mpk` + `model.json`), what `eval` loads from a run directory.
pub const MODEL_STEM: &str = "model";
/// Written last, when a run has reached its length: a run is done when it is there.
pub const FINISHED_FILE: &str = "finished.json";

/// How long a run trains: until `episodes` episodes or `max_frames` emulator frames, whichever
/// comes first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunLength {
    pub episodes: u64,
    pub max_frames: Option<u64>,
}

impl RunLength {
    pub fn of(config: &TrainingConfig) -> Self {
        Self {
            episodes: config.episodes,
            max_frames: config.max_frames,
        }
    }

    /// Whether a run that has played `episodes` episodes and `frames` frames has reached it.
    pub fn reached(&self, episodes: u64, frames: u64) -> bool {
        episodes >= self.episodes || self.max_frames.is_some_and(|max| frames >= max)
    }
}

/// Where a run that reached its length ended, as `finished.json` records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Finished {
    pub episodes: u64,
    pub total_frames: u64,
    pub updates: u64,
    /// Training time, in seconds.
    pub elapsed_s: f64,
}

/// What to do with a run directory that already holds a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartMode {
    /// Refuse it.
    New,
    /// Continue it from its last checkpoint (or start, if there is none).
    Resume,
    /// Delete it and start over.
    Force,
}

/// The directory of one agent's run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into() }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The resolved hyperparameters of the run (a Burn config).
    pub fn config(&self) -> PathBuf {
        self.path.join(CONFIG_FILE)
    }

    /// One row per episode.
    pub fn metrics(&self) -> PathBuf {
        self.path.join(METRICS_FILE)
    }

    /// The evaluations made during training.
    pub fn evaluations(&self) -> PathBuf {
        self.path.join(EVALUATIONS_FILE)
    }

    /// A2C and PPO: one row per update.
    pub fn updates(&self) -> PathBuf {
        self.path.join(UPDATES_FILE)
    }

    /// The folder of the run's checkpoints.
    pub fn checkpoints(&self) -> PathBuf {
        self.path.join(CHECKPOINTS_DIR)
    }

    /// The latest policy, without extension (`model.mpk` and `model.json`).
    pub fn model(&self) -> PathBuf {
        self.path.join(MODEL_STEM)
    }

    /// The folder of the policy's copies at fixed training times.
    pub fn snapshots(&self) -> PathBuf {
        self.path.join(SNAPSHOTS_DIR)
    }

    /// `finished.json`.
    pub fn finished_file(&self) -> PathBuf {
        self.path.join(FINISHED_FILE)
    }

    /// Where the run ended, if it reached its length and wrote everything it had to (its
    /// marker is written last); `None` for a run that is not finished, or whose marker is
    /// unreadable.
    pub fn finished(&self) -> Option<Finished> {
        let text = std::fs::read_to_string(self.finished_file()).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// Whether the run is done for `length`: it finished, at or past it.
    pub fn is_done(&self, length: RunLength) -> bool {
        self.finished()
            .is_some_and(|f| length.reached(f.episodes, f.total_frames))
    }

    /// Records that the run reached its length at `counters`; everything else must be written
    /// first.
    pub fn mark_finished(&self, counters: &Counters) -> Result<()> {
        let finished = Finished {
            episodes: counters.episodes,
            total_frames: counters.total_frames,
            updates: counters.updates,
            elapsed_s: counters.elapsed_s,
        };
        write_atomically(
            &self.finished_file(),
            serde_json::to_string_pretty(&finished)?.as_bytes(),
        )
    }

    /// Withdraws the marker, as a run (re)starts: until it reaches its length again it is not
    /// finished.
    pub fn clear_finished(&self) -> Result<()> {
        match std::fs::remove_file(self.finished_file()) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e)
                .with_context(|| format!("could not remove {}", self.finished_file().display())),
            _ => Ok(()),
        }
    }

    /// Files a run writes in its directory.
    fn files(&self) -> [PathBuf; 9] {
        [
            self.finished_file(),
            self.snapshots(),
            self.config(),
            self.metrics(),
            self.evaluations(),
            self.updates(),
            self.checkpoints(),
            self.path.join(format!("{MODEL_STEM}.mpk")),
            self.path.join(format!("{MODEL_STEM}.json")),
        ]
    }

    /// Whether the directory holds (part of) a run.
    pub fn holds_run(&self) -> bool {
        self.files().iter().any(|p| p.exists())
    }

    /// Refuses, naming them, the directories of `dirs` that already hold a run.
    pub fn refuse_taken<'a>(dirs: impl IntoIterator<Item = &'a RunDir>) -> Result<()> {
        let taken: Vec<String> = dirs
            .into_iter()
            .filter(|d| d.holds_run())
            .map(|d| d.path.display().to_string())
            .collect();
        if !taken.is_empty() {
            bail!(
                "{} already hold{} a run: pass --resume to continue, --force to delete and start \
                 over, or --out to write elsewhere",
                taken.join(", "),
                if taken.len() == 1 { "s" } else { "" }
            );
        }
        Ok(())
    }

    /// Locks the directory (creating it) for this process's training.
    pub fn lock(&self) -> Result<RunLock> {
        RunLock::acquire(&self.path)
    }

    /// Makes the directory ready for `config` under `mode`; returns the agent and counters to
    /// start from: `fresh` from nothing, or restored from the last checkpoint.
    pub fn prepare<A: Checkpointed>(
        &self,
        config: &TrainingConfig,
        mode: StartMode,
        fresh: A,
        device: &DeviceOf<A>,
    ) -> Result<(A, Counters)> {
        match mode {
            StartMode::New => Self::refuse_taken([self])?,
            StartMode::Force => self.clear()?,
            StartMode::Resume if self.config().exists() => {
                self.check_same_run(config)?;
                let mut agent = fresh;
                if let Some(counters) =
                    checkpoint::load_latest(&self.checkpoints(), &mut agent, device)?
                {
                    warn_if_extending_a_partial_batch(config, &counters);
                    // The number of episodes may have changed.
                    write_atomically(&self.config(), config.to_string().as_bytes())?;
                    return Ok((agent, counters));
                }
                // A run that stopped before its first checkpoint starts again from scratch.
                return self.start(config, agent);
            }
            StartMode::Resume => {}
        }
        self.start(config, fresh)
    }

    /// Refuses to resume a run under other hyperparameters: only its length (`episodes`,
    /// `max_frames`) and its snapshots' interval may change, anything else would make a
    /// different run.
    fn check_same_run(&self, config: &TrainingConfig) -> Result<()> {
        let saved = TrainingConfig::read(&self.config())?;
        let comparable = TrainingConfig {
            episodes: config.episodes,
            max_frames: config.max_frames,
            snapshot_every_minutes: config.snapshot_every_minutes,
            ..saved.clone()
        };
        if &comparable != config {
            bail!(
                "{} was started with other hyperparameters than these; resume it with the \
                 same settings (only the number of episodes may change), or use --force to \
                 start over.\n  saved: {}\n  given: {}",
                self.path.display(),
                compact(&saved),
                compact(config)
            );
        }
        Ok(())
    }

    /// Deletes every file of a run (those it writes; nothing else in its directory).
    pub fn clear(&self) -> Result<()> {
        for path in self.files() {
            if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else if path.exists() {
                std::fs::remove_file(&path)
            } else {
                Ok(())
            }
            .with_context(|| format!("could not remove {}", path.display()))?;
        }
        Ok(())
    }

    fn start<A>(&self, config: &TrainingConfig, fresh: A) -> Result<(A, Counters)> {
        std::fs::create_dir_all(&self.path).with_context(|| {
            format!("could not create the run directory {}", self.path.display())
        })?;
        write_atomically(&self.config(), config.to_string().as_bytes())?;
        Ok((fresh, Counters::default()))
    }

    /// `metrics.csv`, cut back to the `episodes` a checkpoint holds, for appending.
    pub fn open_metrics(&self, episodes: u64) -> Result<MetricsWriter> {
        MetricsWriter::open_complete(&self.metrics(), episodes)
    }

    /// `evaluations.csv`, likewise.
    pub fn open_evaluations(&self, episodes: u64) -> Result<CsvLog<EvaluationRecord>> {
        CsvLog::open(&self.evaluations(), episodes)
    }

    /// Writes a checkpoint of `agent` and `counters`, and the latest policy beside it.
    pub fn save_checkpoint<A: Checkpointed>(&self, agent: &A, counters: &Counters) -> Result<()> {
        checkpoint::save(&self.checkpoints(), agent, counters)?;
        agent.save_policy(&self.model())?;
        Ok(())
    }
}

/// A run that ended on a partial batch (its episodes not a multiple of
/// `trajectories_per_update`) made an update of fewer trajectories than an uninterrupted longer
/// run would have; extended, it goes on from there, a run of its own.
fn warn_if_extending_a_partial_batch(config: &TrainingConfig, counters: &Counters) {
    let n = config.trajectories_per_update as u64;
    if !counters.episodes.is_multiple_of(n) && counters.episodes < config.episodes {
        eprintln!(
            "warning: this run ended after {} episodes, a last update of {} trajectories instead of \
             {n}; extended to {} episodes, it will not match a run of {} episodes from the start",
            counters.episodes,
            counters.episodes % n,
            config.episodes,
            config.episodes
        );
    }
}

fn compact(config: &TrainingConfig) -> String {
    serde_json::to_string(config).unwrap_or_default()
}
