//! The training loop: the paper's Algorithm 1, one [`reinforce::iteration`] after another,
//! with the bookkeeping that makes a run resumable (metrics, checkpoints, stop requests)
//! around it.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{anyhow, Result};
use burn::tensor::backend::AutodiffBackend;
use model::{PolicyConfig, PolicySnapshot};
use pong_env::{EnvError, Environment};

use crate::agent::{Agent, ConvAgent, NotFinite};
use crate::checkpoint::{Checkpointed, Counters};
use crate::config::{Algorithm, Network, TrainingConfig};
use crate::eval::{evaluate, GameRules};
use crate::metrics::{CsvLog, EpisodeRecord, EvaluationRecord, MetricsWriter};
use crate::ppo::conv;
use crate::progress::AgentProgress;
use crate::reinforce::{self, ReinforceLearner};
use crate::rollout::{ActionChoice, Trajectory, Workers};
use crate::run_dir::{RunDir, StartMode};
use crate::snapshots::SnapshotTaker;
use crate::tensorboard::RunEvents;

/// Whether training has been asked to stop: asked once per iteration, before it starts, with
/// the seconds this call of [`train`] has trained so far. A stop ends the loop after the update
/// in progress, and the run is checkpointed where it stopped.
pub trait StopRequest {
    fn requested(&self, trained_s: f64) -> bool;
}

/// The flag a Ctrl-C handler sets.
impl StopRequest for AtomicBool {
    fn requested(&self, _trained_s: f64) -> bool {
        self.load(Ordering::SeqCst)
    }
}

/// A stop flag (Ctrl-C, SIGTERM) and a limit on each run's training time (`--max-minutes`).
/// The limit is read off the training loop's own clock, the one snapshots and `metrics.csv`
/// count in, so a run limited to 30 minutes has trained 30 minutes, whatever its start took,
/// and keeps the snapshot of its 30th minute.
pub struct StopAfter<'a> {
    flag: &'a AtomicBool,
    max_minutes: Option<f64>,
    announced: AtomicBool,
}

impl<'a> StopAfter<'a> {
    pub fn new(flag: &'a AtomicBool, max_minutes: Option<f64>) -> Self {
        Self {
            flag,
            max_minutes,
            announced: AtomicBool::new(false),
        }
    }
}

impl StopRequest for StopAfter<'_> {
    fn requested(&self, trained_s: f64) -> bool {
        if self.flag.load(Ordering::SeqCst) {
            return true;
        }
        let Some(minutes) = self.max_minutes else {
            return false;
        };
        let up = trained_s >= minutes * 60.0;
        // Each of an experiment's runs stops on its own clock; the message is said once.
        if up && !self.announced.swap(true, Ordering::SeqCst) {
            let span = if minutes == 1.0 {
                "1 minute is".to_string()
            } else {
                format!("{minutes} minutes are")
            };
            eprintln!("\n{span} up: stopping after the current update");
        }
        up
    }
}

/// How a call to [`train`] ended.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingSummary {
    pub counters: Counters,
    /// Stopped on request before the last episode. A checkpoint of `counters` is there
    /// whenever an episode was played.
    pub stopped: bool,
    /// Mean total reward of the last 100 episodes.
    pub recent_reward: f32,
}

/// Trains one agent with `config` (resolved and checked, see [`crate::config::resolve`]) into
/// the run directory `out`, following Algorithm 1: each iteration samples trajectories with
/// the current policy and takes one gradient step ([`reinforce::iteration`]). With
/// `trajectories_per_update = N`, N emulators made by `make_env` play N episodes at once, one
/// per thread. Episode `e` is seeded from the run's seed and `e` alone, whichever thread plays
/// it, so a resumed run plays exactly the episodes an uninterrupted one would.
///
/// A checkpoint is written every `checkpoint_every` episodes and, when training ends (done,
/// or stopped on request), of its last episode, unless that one is already there.
pub fn train<B: AutodiffBackend, E: Environment>(
    config: &TrainingConfig,
    make_env: &(dyn Fn() -> Result<E, EnvError> + Sync),
    out: &Path,
    mode: StartMode,
    progress: &mut AgentProgress,
    stop: &dyn StopRequest,
    device: &B::Device,
) -> Result<TrainingSummary> {
    if config.algorithm != Algorithm::Reinforce {
        return crate::ppo::train::<B, E>(config, make_env, out, mode, progress, stop, device);
    }
    let env = make_env()?;
    let (inputs, actions) = (env.observation_size(), env.num_actions());
    match config.network {
        Network::Mlp => {
            let policy = PolicyConfig::new()
                .with_input_size(inputs)
                .with_hidden_size(config.hidden_size)
                .with_num_actions(actions);
            let fresh = Agent::with_optimizer(
                policy.init::<B>(config.seed, device),
                config.learning_rate,
                config.optimizer,
                config.max_grad_norm,
            );
            train_learner(
                config, env, make_env, out, mode, progress, stop, device, fresh,
            )
        }
        Network::Conv => {
            let network = conv::network_config(inputs, actions, config.hidden_size)?;
            let fresh = ConvAgent::new(
                network.init::<B>(config.seed, device),
                config.optimizer,
                config.max_grad_norm,
            );
            train_learner(
                config, env, make_env, out, mode, progress, stop, device, fresh,
            )
        }
    }
}

/// Trains `fresh` (or the learner its last checkpoint holds) with REINFORCE, its first
/// trajectory of each update played on `env`.
#[allow(clippy::too_many_arguments)]
fn train_learner<L: ReinforceLearner, E: Environment>(
    config: &TrainingConfig,
    mut env: E,
    make_env: &(dyn Fn() -> Result<E, EnvError> + Sync),
    out: &Path,
    mode: StartMode,
    progress: &mut AgentProgress,
    stop: &dyn StopRequest,
    device: &crate::checkpoint::DeviceOf<L>,
    fresh: L,
) -> Result<TrainingSummary> {
    let run = RunDir::new(out);
    let _lock = run.lock()?;
    let (mut agent, mut counters) = run.prepare(config, mode, fresh, device)?;
    let mut metrics = run.open_metrics(counters.episodes)?;
    let mut evaluations = match config.eval_every {
        Some(_) => Some(run.open_evaluations(counters.episodes)?),
        None => None,
    };
    let mut events = RunEvents::open(&run, &counters, config.trajectories_per_update)?;
    let elapsed_before = counters.elapsed_s;
    let mut snapshots = SnapshotTaker::new(config.snapshot_every_minutes, counters.elapsed_s);

    std::thread::scope(|scope| -> Result<TrainingSummary> {
        let workers =
            Workers::<L::Sampler>::start(scope, make_env, config.trajectories_per_update - 1);
        // Training time counts from when every emulator is ready (loading one takes ~0.1 s).
        let started = Instant::now();
        // The episodes of the newest checkpoint: a resumed run starts from one.
        let mut checkpointed = counters.episodes;
        // The stop request is read once per iteration, here: whatever moment it arrives at,
        // the loop ends with the checkpoint after it.
        while !length_reached(config, &counters)
            && !stop.requested(counters.elapsed_s - elapsed_before)
        {
            let first = counters.episodes;
            let n = (config.episodes - first).min(config.trajectories_per_update as u64) as usize;
            let played = reinforce::iteration(config, &mut env, &workers, &mut agent, first, n)
                .map_err(|e| match e.downcast::<NotFinite>() {
                    Ok(not_finite) => {
                        let kept = if checkpointed > 0 {
                            format!(
                                "the last good checkpoint, of episode {checkpointed}, is kept in {}",
                                run.checkpoints().display()
                            )
                        } else {
                            "no checkpoint had been written yet".to_string()
                        };
                        anyhow!(
                            "episode {}: {not_finite}. Training stopped; {kept} (a smaller \
                             learning rate may help)",
                            first + 1,
                        )
                    }
                    Err(e) => e,
                })?;

            for (trajectory, loss) in &played {
                counters.episodes += 1;
                counters.total_frames += trajectory.info.episode_frames;
                counters.elapsed_s = elapsed_before + started.elapsed().as_secs_f64();
                let record = episode_record(&counters, trajectory, *loss);
                metrics.append(&record)?;
                events.episode(&record)?;
                progress.episode(&record);
            }
            snapshots.take_due(&run.snapshots(), &counters, |path| agent.save_policy(path))?;
            let crossed = |every: u64| counters.episodes / every > first / every;
            if let (Some(every), Some(log), Some(policy)) = (
                config.eval_every,
                evaluations.as_mut(),
                agent.evaluation_policy(),
            ) {
                if crossed(every) {
                    evaluate_during_training(
                        policy,
                        config,
                        &counters,
                        config.trajectories_per_update,
                        log,
                        &mut events,
                    )?;
                }
            }
            if crossed(config.checkpoint_every) {
                events.sync()?;
                save_checkpoint(&run, &mut metrics, evaluations.as_mut(), &agent, &counters)?;
                checkpointed = counters.episodes;
            }
        }
        if counters.episodes > checkpointed {
            events.sync()?;
            save_checkpoint(&run, &mut metrics, evaluations.as_mut(), &agent, &counters)?;
        }
        Ok(TrainingSummary {
            stopped: !length_reached(config, &counters),
            counters: counters.clone(),
            recent_reward: progress.mean_recent_reward(),
        })
    })
}

/// Whether the run has played its length: `episodes`, or `max_frames` when given.
pub(crate) fn length_reached(config: &TrainingConfig, counters: &Counters) -> bool {
    counters.episodes >= config.episodes
        || config
            .max_frames
            .is_some_and(|frames| counters.total_frames >= frames)
}

/// Makes the logs durable, then writes the checkpoint, so that no checkpoint is ahead of them.
pub(crate) fn save_checkpoint<A: Checkpointed>(
    run: &RunDir,
    metrics: &mut MetricsWriter,
    evaluations: Option<&mut CsvLog<EvaluationRecord>>,
    agent: &A,
    counters: &Counters,
) -> Result<()> {
    metrics.sync()?;
    if let Some(log) = evaluations {
        log.sync()?;
    }
    run.save_checkpoint(agent, counters)
}

fn episode_record(counters: &Counters, trajectory: &Trajectory, loss: f32) -> EpisodeRecord {
    let steps = trajectory.len() as u64;
    EpisodeRecord {
        episode: counters.episodes,
        steps,
        episode_frames: trajectory.info.episode_frames,
        total_frames: counters.total_frames,
        total_reward: trajectory.total_reward(),
        mean_reward_per_step: trajectory.total_reward() / steps.max(1) as f32,
        loss,
        agent_points: trajectory.info.agent_points,
        computer_points: trajectory.info.computer_points,
        wall_clock_s: counters.elapsed_s,
    }
}

/// A few games with the current policy, sampled and greedy, on `threads` threads, appended to
/// `evaluations.csv`.
pub(crate) fn evaluate_during_training(
    policy: &PolicySnapshot,
    config: &TrainingConfig,
    counters: &Counters,
    threads: usize,
    log: &mut CsvLog<EvaluationRecord>,
    events: &mut RunEvents,
) -> Result<()> {
    for (choice, name) in [
        (ActionChoice::Sample, "sampled"),
        (ActionChoice::Greedy, "greedy"),
    ] {
        let seed = config.seed ^ counters.episodes.rotate_left(32);
        let e = evaluate(
            policy,
            GameRules::of(config),
            config.eval_games,
            seed,
            choice,
            threads,
        )?;
        let record = EvaluationRecord {
            episode: counters.episodes,
            total_frames: counters.total_frames,
            wall_clock_s: counters.elapsed_s,
            actions: name.to_string(),
            games: e.games,
            wins: e.wins,
            losses: e.losses,
            win_rate: e.win_rate,
            mean_points_for: e.mean_points_for,
            mean_points_against: e.mean_points_against,
            mean_score: e.mean_score,
            mean_score_low: Some(e.mean_score_low),
            mean_score_high: Some(e.mean_score_high),
        };
        log.append(&record)?;
        events.evaluation(&record)?;
    }
    Ok(())
}
