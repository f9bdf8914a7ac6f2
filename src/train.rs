//! The run loop, for every algorithm and network: one update after another (the paper's
//! Algorithm 1 for REINFORCE, rollouts and epochs for A2C and PPO, each an
//! [`crate::algorithm::Algorithm`]), with the bookkeeping that makes a run resumable around
//! it: the run's lock, start or resume, metrics, evaluations during training, snapshots,
//! checkpoints, stop requests and the summary.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{anyhow, Result};
use burn::tensor::backend::AutodiffBackend;
use model::{ActorCriticConfig, PolicyConfig, PolicyWeights};
use pong_env::Environment;

use crate::agent::{ActorCriticAgent, ConvAgent, PolicyAgent};
use crate::algorithm::{Algorithm, Diverged, MakeEnv, Update};
use crate::checkpoint::{Checkpointed, Counters, DeviceOf};
use crate::config::{self, Network, TrainingConfig};
use crate::conv;
use crate::eval::evaluate;
use crate::metrics::{CsvLog, EvaluationRecord, MetricsWriter, UpdateRecord};
use crate::play::ActionChoice;
use crate::ppo::Ppo;
use crate::progress::AgentProgress;
use crate::reinforce::Reinforce;
use crate::run_dir::{RunDir, RunLength, StartMode};
use crate::snapshots::SnapshotTaker;
use crate::tensorboard::RunEvents;

/// Whether training has been asked to stop: asked once per iteration, before it starts, with
/// the seconds the run has trained so far, in all its processes (its checkpoints carry them). A stop ends the loop after the update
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
/// and keeps the snapshot of its 30th minute. The minutes are the run's, not the process's: a
/// run resumed (or requeued) under the same limit stops at the same total.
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
            eprintln!(
                "\nthe run has trained {:.1} minutes, --max-minutes {minutes}: stopping, \
                 checkpoint written (a larger --max-minutes trains it longer)",
                trained_s / 60.0
            );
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
/// the run directory `out`, on emulators made by `make_env`, until its length (`episodes`, or
/// `max_frames`) is played or `stop` asks (read once per update). Episode `e` of REINFORCE and
/// emulator `k` of A2C and PPO are seeded from the run's seed and `e` or `k` alone, whichever
/// thread plays them, so a resumed run plays exactly what an uninterrupted one would.
///
/// A checkpoint is written every `checkpoint_every` episodes and, when training ends (done,
/// or stopped on request), of where it ended, unless that one is already there.
pub fn train<B: AutodiffBackend, E: Environment>(
    config: &TrainingConfig,
    make_env: &MakeEnv<E>,
    out: &Path,
    mode: StartMode,
    progress: &mut AgentProgress,
    stop: &dyn StopRequest,
    device: &B::Device,
) -> Result<TrainingSummary> {
    let probe = make_env()?;
    let (inputs, actions) = (probe.observation_size(), probe.num_actions());
    drop(probe);
    let run = Run {
        config,
        make_env,
        out,
        mode,
        progress,
        stop,
    };
    let conv_agent = || -> Result<ConvAgent<B>> {
        let network = conv::network_config(inputs, actions, config.hidden_size)?;
        Ok(ConvAgent::new(
            network.init::<B>(config.seed, device),
            config.optimizer,
            config.max_grad_norm,
        ))
    };
    let policy = PolicyConfig::new()
        .with_input_size(inputs)
        .with_hidden_size(config.hidden_size)
        .with_num_actions(actions);
    match (config.algorithm, config.network) {
        (config::Algorithm::Reinforce, Network::Mlp) => {
            let agent = PolicyAgent::with_optimizer(
                policy.init::<B>(config.seed, device),
                config.learning_rate,
                config.optimizer,
                config.max_grad_norm,
            );
            run.until_done(agent, &Reinforce::new(config), device)
        }
        (config::Algorithm::Reinforce, Network::Conv) => {
            run.until_done(conv_agent()?, &Reinforce::new(config), device)
        }
        // The policy and its value head (their own hidden layer, or the policy's).
        (_, Network::Mlp) => {
            let network =
                ActorCriticConfig::new(policy).with_value_hidden_size(config.value_hidden());
            let agent = ActorCriticAgent::new(
                network.init::<B>(config.seed, device),
                config.optimizer,
                config.max_grad_norm,
                device,
            );
            run.until_done(agent, &Ppo::new(config), device)
        }
        (_, Network::Conv) => run.until_done(conv_agent()?, &Ppo::new(config), device),
    }
}

/// One run to train: where, how it starts, and what stops it.
struct Run<'a, E> {
    config: &'a TrainingConfig,
    make_env: &'a MakeEnv<'a, E>,
    out: &'a Path,
    mode: StartMode,
    progress: &'a mut AgentProgress,
    stop: &'a dyn StopRequest,
}

impl<E: Environment> Run<'_, E> {
    /// Trains `fresh` (or the agent its last checkpoint holds) with `algorithm`.
    fn until_done<A: Checkpointed>(
        self,
        fresh: A,
        algorithm: &dyn Algorithm<A, E>,
        device: &DeviceOf<A>,
    ) -> Result<TrainingSummary> {
        let Run {
            config,
            make_env,
            out,
            mode,
            progress,
            stop,
        } = self;
        let run = RunDir::new(out);
        let _lock = run.lock()?;
        let (mut agent, mut counters) = run.prepare(config, mode, fresh, device)?;
        run.clear_finished()?;
        let mut logs = RunLogs::open(&run, config, algorithm.logs_updates(), &counters)?;
        let elapsed_before = counters.elapsed_s;
        let mut snapshots = SnapshotTaker::new(config.snapshot_every_minutes, counters.elapsed_s);
        let evaluation_threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(config.threads());

        std::thread::scope(|scope| -> Result<TrainingSummary> {
            let mut updater = algorithm.start(scope, make_env, &counters)?;
            // Training time counts from when every emulator is ready.
            let started = Instant::now();
            // Where the newest checkpoint stands: a resumed run starts from one.
            let mut checkpointed = (counters.episodes, counters.updates);
            // The stop request is read once per update, here: whatever moment it arrives at,
            // the loop ends with the checkpoint after it.
            while !length_reached(config, &counters) && !stop.requested(counters.elapsed_s) {
                let episodes_before = counters.episodes;
                let update = updater
                    .update(&mut agent, &counters)
                    .map_err(|e| stopped_on(e, checkpointed.0, &run))?;

                // The update's episodes and its row share its end's training time.
                let elapsed_s = elapsed_before + started.elapsed().as_secs_f64();
                logs.record(update, &mut counters, elapsed_s, progress)?;

                snapshots.take_due(&run.snapshots(), &counters, |path| agent.save_policy(path))?;
                let crossed = |every: u64| counters.episodes / every > episodes_before / every;
                if let (Some(every), Some(log), Some(policy)) = (
                    config.eval_every,
                    logs.evaluations.as_mut(),
                    agent.evaluation_policy(),
                ) {
                    if crossed(every) {
                        evaluate_during_training(
                            policy,
                            config,
                            &counters,
                            evaluation_threads,
                            log,
                            &mut logs.events,
                        )?;
                    }
                }
                if crossed(config.checkpoint_every) {
                    save_checkpoint(&run, &mut logs, &agent, &counters)?;
                    checkpointed = (counters.episodes, counters.updates);
                }
            }
            if (counters.episodes, counters.updates) != checkpointed {
                save_checkpoint(&run, &mut logs, &agent, &counters)?;
            }
            // Last of all, once its logs, checkpoint and model are written: done.
            if length_reached(config, &counters) {
                run.mark_finished(&counters)?;
            }
            Ok(TrainingSummary {
                stopped: !length_reached(config, &counters),
                counters: counters.clone(),
                recent_reward: progress.mean_recent_reward(),
            })
        })
    }
}

/// The error a number that is not finite stops training with, naming the checkpoint kept.
fn stopped_on(e: anyhow::Error, checkpointed_episodes: u64, run: &RunDir) -> anyhow::Error {
    match e.downcast::<Diverged>() {
        Ok(Diverged { at, not_finite }) => {
            let kept = if checkpointed_episodes > 0 {
                format!(
                    "the last good checkpoint, of episode {checkpointed_episodes}, is kept in {}",
                    run.checkpoints().display()
                )
            } else {
                "no checkpoint had been written yet".to_string()
            };
            anyhow!(
                "{at}: {not_finite}. Training stopped; {kept} (a smaller learning rate may help)"
            )
        }
        Err(e) => e,
    }
}

/// The run's logs: `metrics.csv`, `updates.csv` (A2C, PPO), `evaluations.csv` (when asked
/// for) and the TensorBoard events, each opened at the counters the run starts from.
struct RunLogs {
    metrics: MetricsWriter,
    updates: Option<CsvLog<UpdateRecord>>,
    evaluations: Option<CsvLog<EvaluationRecord>>,
    events: RunEvents,
}

impl RunLogs {
    fn open(
        run: &RunDir,
        config: &TrainingConfig,
        logs_updates: bool,
        counters: &Counters,
    ) -> Result<Self> {
        let updates = match logs_updates {
            true => Some(CsvLog::open(&run.updates(), counters.updates)?),
            false => None,
        };
        let evaluations = match config.eval_every {
            Some(_) => Some(run.open_evaluations(counters.episodes)?),
            None => None,
        };
        Ok(Self {
            metrics: run.open_metrics(counters.episodes)?,
            updates,
            evaluations,
            events: RunEvents::open(run, counters)?,
        })
    }

    /// Counts `update` into `counters`, its episodes and its row at training time
    /// `elapsed_s`, and writes their rows.
    fn record(
        &mut self,
        update: Update,
        counters: &mut Counters,
        elapsed_s: f64,
        progress: &mut AgentProgress,
    ) -> Result<()> {
        if update.record.is_some() {
            counters.updates += 1;
        }
        if let Some(states) = update.emulators {
            counters.emulators = states;
        }
        counters.elapsed_s = elapsed_s;
        for episode in &update.episodes {
            counters.episodes += 1;
            counters.total_frames += episode.info.episode_frames;
            let record = episode.record(counters);
            self.metrics.append(&record)?;
            self.events.episode(&record)?;
            progress.episode(&record);
        }
        if let (Some(mut record), Some(log)) = (update.record, self.updates.as_mut()) {
            record.update = counters.updates;
            record.episodes = counters.episodes;
            record.total_frames = counters.total_frames;
            record.wall_clock_s = counters.elapsed_s;
            log.append(&record)?;
            self.events.update(&record)?;
        }
        Ok(())
    }
}

/// Whether the run has played its length: `episodes`, or `max_frames` when given.
pub fn length_reached(config: &TrainingConfig, counters: &Counters) -> bool {
    RunLength::of(config).reached(counters.episodes, counters.total_frames)
}

/// Makes the logs durable, then writes the checkpoint, so that no checkpoint is ahead of them.
fn save_checkpoint<A: Checkpointed>(
    run: &RunDir,
    logs: &mut RunLogs,
    agent: &A,
    counters: &Counters,
) -> Result<()> {
    logs.events.sync()?;
    if let Some(log) = logs.updates.as_mut() {
        log.sync()?;
    }
    logs.metrics.sync()?;
    if let Some(log) = logs.evaluations.as_mut() {
        log.sync()?;
    }
    run.save_checkpoint(agent, counters)
}

/// A few games with the current policy, sampled and greedy, on `threads` threads, appended to
/// `evaluations.csv`.
fn evaluate_during_training(
    policy: &PolicyWeights,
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
            config.rules(),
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
