//! Running agents: an experiment's agents concurrently, a thread and an emulator each.

use anyhow::{bail, Context, Result};
use std::path::PathBuf;

use pong_env::Pong;

use crate::backend::{self, Training};
use crate::config::TrainingConfig;
use crate::progress::ProgressBoard;
use crate::run_dir::{RunDir, StartMode};
use crate::train::{train, StopRequest, TrainingSummary};

/// One agent to train into a run directory.
#[derive(Debug, Clone)]
pub struct AgentRun {
    pub name: String,
    pub config: TrainingConfig,
    pub out: PathBuf,
}

/// Trains one agent in Pong on the compiled-in backend.
pub fn train_pong(
    run: &AgentRun,
    mode: StartMode,
    board: &ProgressBoard,
    stop: &(dyn StopRequest + Sync),
) -> Result<TrainingSummary> {
    let pong = run.config.pong();
    let make_env = || Pong::new(pong.clone());
    let mut progress = board
        .agent(&run.name, 0, run.config.episodes)
        .with_frame_budget(run.config.max_frames);
    let result = train::<Training, _>(
        &run.config,
        &make_env,
        &run.out,
        mode,
        &mut progress,
        stop,
        &backend::device(),
    )
    .with_context(|| format!("training {}", run.name));
    match &result {
        // A stopped run is checkpointed at its last episode (see `train`).
        Ok(s) if s.stopped && s.counters.episodes == 0 => {
            progress.finish("stopped before the first episode; nothing to resume")
        }
        Ok(s) if s.stopped => progress.finish(&format!(
            "stopped after {} episodes, checkpoint written; continue with --resume",
            s.counters.episodes
        )),
        Ok(s) => progress.finish(&format!(
            "done: {} episodes, {} frames, reward(100) {:+.2}",
            s.counters.episodes, s.counters.total_frames, s.recent_reward
        )),
        Err(_) => progress.finish("failed"),
    }
    result
}

/// Trains `runs` concurrently, a thread each. Refuses before starting any if one of their
/// directories already holds a run and `mode` is [`StartMode::New`].
pub fn train_all(
    runs: &[AgentRun],
    mode: StartMode,
    stop: &(dyn StopRequest + Sync),
) -> Result<Vec<TrainingSummary>> {
    if mode == StartMode::New {
        let dirs: Vec<RunDir> = runs.iter().map(|r| RunDir::new(&r.out)).collect();
        RunDir::refuse_taken(&dirs)?;
    }
    let board = ProgressBoard::new();
    let results: Vec<Result<TrainingSummary>> = std::thread::scope(|scope| {
        let handles: Vec<_> = runs
            .iter()
            .map(|run| {
                let board = board.clone();
                scope.spawn(move || train_pong(run, mode, &board, stop))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a training thread panicked")))
            })
            .collect()
    });
    let mut summaries = Vec::new();
    let mut errors = Vec::new();
    for result in results {
        match result {
            Ok(s) => summaries.push(s),
            Err(e) => errors.push(format!("{e:#}")),
        }
    }
    if !errors.is_empty() {
        bail!("{}", errors.join("\n"));
    }
    Ok(summaries)
}
