//! What an algorithm gives the run loop ([`crate::train`]): one update at a time, with the
//! episodes it finished and what it measured. REINFORCE ([`crate::reinforce`]) and A2C/PPO
//! ([`crate::ppo`]) each implement [`Algorithm`]; the loop does everything else (the lock,
//! start and resume, metrics, evaluations, snapshots, checkpoints, stop requests).
//!
//! Adding an algorithm is a module implementing [`Algorithm`], a variant of
//! [`crate::config::Algorithm`] and its checks in the config.

use std::thread::Scope;

use anyhow::Result;
use pong_env::{EnvError, Environment, Info};

use crate::agent::NotFinite;
use crate::checkpoint::{Counters, EmulatorState};
use crate::metrics::{EpisodeRecord, UpdateRecord};

/// Makes one emulator. It is called on the thread that plays it: ALE is not `Send`.
pub type MakeEnv<'a, E> = dyn Fn() -> Result<E, EnvError> + Sync + 'a;

/// An algorithm, for the run loop: it starts its emulators, then updates agent `A` when asked.
pub trait Algorithm<A, E: Environment> {
    /// Whether it writes a row of `updates.csv` per update (A2C, PPO) or not (REINFORCE, whose
    /// update is an episode's row of `metrics.csv`).
    fn logs_updates(&self) -> bool;

    /// Starts its emulators in `scope`, made by `make_env`, each where `counters` (a new run's,
    /// or a checkpoint's) leaves it.
    fn start<'s, 'e: 's>(
        &'e self,
        scope: &'s Scope<'s, 'e>,
        make_env: &'e MakeEnv<'e, E>,
        counters: &Counters,
    ) -> Result<Box<dyn Updates<A> + 's>>
    where
        A: 's,
        E: 's;
}

/// A started algorithm.
pub trait Updates<A> {
    /// One update of `agent`, the run standing at `counters`: play with the current policy,
    /// then step it. A number that is not finite is a [`Diverged`] error.
    fn update(&mut self, agent: &mut A, counters: &Counters) -> Result<Update>;
}

/// What one update did.
#[derive(Debug, Default)]
pub struct Update {
    /// The episodes it finished, in the order of their rows in `metrics.csv`.
    pub episodes: Vec<Episode>,
    /// Its row of `updates.csv` (A2C, PPO): what it measured; the run loop fills in the
    /// counters (update, episodes, frames, training time).
    pub record: Option<UpdateRecord>,
    /// Where each emulator stands after it, for the checkpoint (A2C and PPO, whose episodes
    /// run across updates).
    pub emulators: Option<Vec<EmulatorState>>,
}

/// An episode an update finished.
#[derive(Debug, Clone)]
pub struct Episode {
    pub steps: u64,
    pub total_reward: f32,
    /// The environment's info after its last step.
    pub info: Info,
    /// The loss of the update that followed its end.
    pub loss: f32,
}

impl Episode {
    /// Its row of `metrics.csv`, `counters` already counting it.
    pub fn record(&self, counters: &Counters) -> EpisodeRecord {
        EpisodeRecord {
            episode: counters.episodes,
            steps: self.steps,
            episode_frames: self.info.episode_frames,
            total_frames: counters.total_frames,
            total_reward: self.total_reward,
            mean_reward_per_step: self.total_reward / self.steps.max(1) as f32,
            loss: self.loss,
            agent_points: self.info.agent_points,
            computer_points: self.info.computer_points,
            wall_clock_s: counters.elapsed_s,
        }
    }
}

/// A number that was not finite, and where ("episode 12", "update 3"): training stops there,
/// the last good checkpoint kept.
#[derive(Debug, thiserror::Error)]
#[error("{at}: {not_finite}")]
pub struct Diverged {
    pub at: String,
    pub not_finite: NotFinite,
}
