//! Where a run of a sweep stands: episodes, frames, recent reward, its state.

use std::fmt;
use std::path::Path;

use anyhow::Result;

use super::{ATTEMPT_MARK, LOG_FILE};
use crate::config::TrainingConfig;
use crate::files::RunLock;
use crate::metrics::{read_metrics, EpisodeRecord};
use crate::run_dir::{RunDir, RunLength};

/// Complete rows of a run's metrics.csv; 0 when it has none.
pub(super) fn completed_episodes(dir: &Path) -> u64 {
    read_metrics(&RunDir::new(dir).metrics()).map_or(0, |rows| rows.len() as u64)
}

/// The episode of the newest checkpoint in a run directory; 0 when it has none.
pub(super) fn newest_checkpoint(dir: &Path) -> u64 {
    std::fs::read_dir(RunDir::new(dir).checkpoints())
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            e.file_name()
                .to_str()?
                .strip_prefix("episode-")?
                .parse()
                .ok()
        })
        .max()
        .unwrap_or(0)
}

/// Where a run stands.
#[derive(Debug, Clone, PartialEq)]
pub enum RunState {
    /// Nothing trained yet.
    NotStarted,
    /// A process trains it now (its lock is held).
    Running,
    /// It reached its length and wrote everything (its `finished.json`).
    Done,
    /// Stopped before the end (Ctrl-C, SIGTERM, --max-minutes, a kill): continue with --resume.
    Stopped,
    /// Its last attempt ended with this error (from its train.log).
    Failed(String),
}

impl fmt::Display for RunState {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        match self {
            RunState::NotStarted => f.write_str("not started"),
            RunState::Running => f.write_str("running"),
            RunState::Done => f.write_str("done"),
            RunState::Stopped => f.write_str("stopped"),
            RunState::Failed(_) => f.write_str("failed"),
        }
    }
}

/// A run's progress, from its directory.
#[derive(Debug, Clone, PartialEq)]
pub struct RunProgress {
    pub episodes: u64,
    pub frames: u64,
    /// How long it trains; `None` when neither the sweep nor its config.json says.
    pub length: Option<RunLength>,
    /// Mean total reward of the last 100 episodes.
    pub recent_reward: Option<f32>,
    pub state: RunState,
}

/// Reads where the run in `dir` stands; `length` is its length if known (else its
/// config.json's). It is done once it wrote that it finished at or past that length.
pub fn run_progress(dir: &Path, length: Option<RunLength>) -> Result<RunProgress> {
    let run = RunDir::new(dir);
    let rows: Vec<EpisodeRecord> = if run.metrics().exists() {
        read_metrics(&run.metrics())?
    } else {
        Vec::new()
    };
    let length = match length {
        Some(length) => Some(length),
        None if run.config().exists() => Some(RunLength::of(&TrainingConfig::read(&run.config())?)),
        None => None,
    };
    let last = rows.iter().rev().take(100);
    let recent_reward = (!rows.is_empty())
        .then(|| last.clone().map(|r| r.total_reward).sum::<f32>() / last.count() as f32);
    let state = if RunLock::is_held(dir)? {
        RunState::Running
    } else if length.is_some_and(|length| run.is_done(length)) {
        RunState::Done
    } else if let Some(error) = last_error(&dir.join(LOG_FILE)) {
        RunState::Failed(error)
    } else if run.holds_run() {
        RunState::Stopped
    } else {
        RunState::NotStarted
    };
    Ok(RunProgress {
        episodes: rows.len() as u64,
        frames: rows.last().map_or(0, |r| r.total_frames),
        length,
        recent_reward,
        state,
    })
}

/// The lines of the last attempt in a run's train.log.
pub(super) fn last_attempt(log: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    let start = lines
        .iter()
        .rposition(|l| l.starts_with(ATTEMPT_MARK))
        .map_or(0, |i| i + 1);
    lines[start..].iter().map(|l| l.to_string()).collect()
}

/// The error the last attempt in `log` ended with (`error: ...` and what follows), if any.
pub(super) fn last_error(log: &Path) -> Option<String> {
    let lines = last_attempt(log);
    let at = lines.iter().rposition(|l| l.starts_with("error: "))?;
    Some(lines[at..].join("\n"))
}

/// The last `n` lines of the last attempt in `log`.
pub(super) fn log_tail(log: &Path, n: usize) -> Vec<String> {
    let lines = last_attempt(log);
    let skip = lines.len().saturating_sub(n);
    lines.into_iter().skip(skip).collect()
}
