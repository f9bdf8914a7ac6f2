//! The training loop: the paper's Algorithm 1, with the bookkeeping that makes a run
//! resumable (metrics, checkpoints, stop requests) around it.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use burn::tensor::backend::AutodiffBackend;
use model::PolicyConfig;
use model::PolicySnapshot;
use pong_env::{EnvError, Environment};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;

use crate::checkpoint::{self, Counters};
use crate::config::TrainingConfig;
use crate::eval::evaluate;
use crate::files::{write_atomically, RunLock};
use crate::metrics::{CsvLog, EpisodeRecord, EvaluationRecord, MetricsWriter};
use crate::progress::AgentProgress;
use crate::reinforce::{
    advantages, normalize, reward_to_go, reward_to_go_per_point, sample_trajectory, ActionChoice,
    Agent, Keep, Trajectory,
};

/// File names inside a run directory.
pub const CONFIG_FILE: &str = "config.json";
pub const METRICS_FILE: &str = "metrics.csv";
pub const CHECKPOINTS_DIR: &str = "checkpoints";
pub const EVALUATIONS_FILE: &str = "evaluations.csv";
/// The latest trained policy (`model.mpk` + `model.json`), what `eval` loads from a run directory.
pub const MODEL_STEM: &str = "model";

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

/// How a call to [`train`] ended.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingSummary {
    pub counters: Counters,
    /// Stopped on request before the last episode.
    pub stopped: bool,
    /// Mean total reward of the last 100 episodes.
    pub recent_reward: f32,
}

/// Seeds of episode `episode` (0-based) of a run: derived, so that a resumed run plays
/// exactly the episodes an uninterrupted one would.
pub fn episode_seeds(seed: u64, episode: u64) -> (u64, u64) {
    let mix = |x: u64| {
        let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let base = mix(seed ^ mix(episode));
    (mix(base ^ 1), mix(base ^ 2))
}

/// Trains one agent into the run directory `out`, following Algorithm 1: sample trajectories
/// with the current policy, compute their reward-to-go, subtract the baseline and take one
/// gradient step on the summed loss. The paper samples one trajectory per update; with
/// `trajectories_per_update = N`, N emulators made by `make_env` play N episodes at once, one
/// per thread, and the update sums their losses (the gradient of N episodes; Adam's step size
/// does not grow with it). Episode `e` is seeded from the run's seed and `e` alone, whichever
/// thread plays it.
pub fn train<B: AutodiffBackend, E: Environment>(
    config: &TrainingConfig,
    make_env: &(dyn Fn() -> Result<E, EnvError> + Sync),
    out: &Path,
    mode: StartMode,
    progress: &mut AgentProgress,
    stop: &AtomicBool,
    device: &B::Device,
) -> Result<TrainingSummary> {
    let problems = config.problems();
    if !problems.is_empty() {
        bail!("invalid hyperparameters:\n  {}", problems.join("\n  "));
    }
    let mut env = make_env()?;
    let policy_config = PolicyConfig::new()
        .with_input_size(env.observation_size())
        .with_hidden_size(config.hidden_size)
        .with_num_actions(env.num_actions());
    let fresh = Agent::with_optimizer(
        policy_config.init::<B>(config.seed, device),
        config.learning_rate,
        config.optimizer,
        config.max_grad_norm,
    );
    let _lock = RunLock::acquire(out)?;
    let (mut agent, mut counters) = prepare_run_dir(out, config, mode, fresh, device)?;
    let mut metrics = MetricsWriter::open_complete(&out.join(METRICS_FILE), counters.episodes)?;
    let mut evaluations = match config.eval_every {
        Some(_) => Some(CsvLog::<EvaluationRecord>::open(
            &out.join(EVALUATIONS_FILE),
            counters.episodes,
        )?),
        None => None,
    };
    let elapsed_before = counters.elapsed_s;

    std::thread::scope(|scope| -> Result<TrainingSummary> {
        let workers = Workers::start(scope, make_env, config.trajectories_per_update - 1);
        // Training time counts from when every emulator is ready (loading one takes ~0.1 s).
        let started = Instant::now();
        while counters.episodes < config.episodes && !stop.load(Ordering::SeqCst) {
            let first = counters.episodes;
            let n = (config.episodes - first).min(config.trajectories_per_update as u64) as usize;

            // Sample trajectories tau = (s_0, a_0, r_1, ..., s_T) with the current policy.
            let trajectories = sample_batch(config.seed, &mut env, &workers, &agent, first, n)?;
            // Reward-to-go R_t (Algorithm 2), minus the baseline b.
            let mut advantages: Vec<Vec<f32>> = trajectories
                .iter()
                .map(|t| advantages(&returns(config, &t.rewards), config.baseline))
                .collect();
            if config.normalize_advantages {
                normalize_batch(&mut advantages);
            }
            // L = sum_t -log pi(a_t | s_t) (R_t - b), summed over the trajectories; one step.
            let batch: Vec<(&Trajectory, &[f32])> = trajectories
                .iter()
                .zip(&advantages)
                .map(|(t, a)| (t, a.as_slice()))
                .collect();
            let losses = agent.update_batch(&batch).map_err(|e| {
                anyhow::anyhow!(
                    "episode {}: {e}. Training stopped; the last good checkpoint is kept in {} \
                     (a smaller learning rate may help)",
                    first + 1,
                    out.join(CHECKPOINTS_DIR).display()
                )
            })?;

            for (trajectory, loss) in trajectories.iter().zip(losses) {
                counters.episodes += 1;
                counters.total_frames += trajectory.info.episode_frames;
                counters.elapsed_s = elapsed_before + started.elapsed().as_secs_f64();
                let record = episode_record(&counters, trajectory, loss);
                metrics.append(&record)?;
                progress.episode(&record);
            }
            let crossed = |every: u64| counters.episodes / every > first / every;
            if let (Some(every), Some(log)) = (config.eval_every, evaluations.as_mut()) {
                if crossed(every) {
                    evaluate_during_training(&agent, config, &counters, log)?;
                }
            }
            let last = counters.episodes == config.episodes || stop.load(Ordering::SeqCst);
            if crossed(config.checkpoint_every) || last {
                metrics.sync()?;
                if let Some(log) = evaluations.as_mut() {
                    log.sync()?;
                }
                save_checkpoint(out, &agent, &counters)?;
            }
        }
        Ok(TrainingSummary {
            stopped: counters.episodes < config.episodes,
            counters: counters.clone(),
            recent_reward: progress.mean_recent_reward(),
        })
    })
}

/// The reward-to-go the config asks for.
fn returns(config: &TrainingConfig, rewards: &[f32]) -> Vec<f32> {
    let gamma = config.gamma as f32;
    if config.restart_return_at_point {
        reward_to_go_per_point(rewards, gamma)
    } else {
        reward_to_go(rewards, gamma)
    }
}

/// Normalises the advantages of all the update's steps together.
fn normalize_batch(advantages: &mut [Vec<f32>]) {
    let mut all: Vec<f32> = advantages.iter().flatten().copied().collect();
    normalize(&mut all);
    let mut values = all.into_iter();
    for a in advantages.iter_mut().flat_map(|a| a.iter_mut()) {
        *a = values.next().expect("same length");
    }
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

/// Plays episode `episode` (0-based) of a run seeded `seed` with `policy`.
fn play_episode(
    seed: u64,
    episode: u64,
    env: &mut impl Environment,
    policy: &PolicySnapshot,
) -> Result<Trajectory, EnvError> {
    let (sampling_seed, env_seed) = episode_seeds(seed, episode);
    let mut rng = ChaCha8Rng::seed_from_u64(sampling_seed);
    sample_trajectory(
        env,
        policy,
        ActionChoice::Sample,
        &mut rng,
        Some(env_seed),
        Keep::Trajectory,
    )
}

/// Episodes `first..first + n`: the first on this thread's emulator, the others on the workers'.
fn sample_batch<B: AutodiffBackend>(
    seed: u64,
    env: &mut impl Environment,
    workers: &Workers,
    agent: &Agent<B>,
    first: u64,
    n: usize,
) -> Result<Vec<Trajectory>> {
    for (k, worker) in workers.jobs.iter().enumerate().take(n - 1) {
        worker
            .send(Job {
                seed,
                episode: first + 1 + k as u64,
                policy: agent.shared_snapshot(),
            })
            .map_err(|_| anyhow::anyhow!("a sampling thread stopped"))?;
    }
    let mut trajectories = vec![play_episode(seed, first, env, agent.snapshot())?];
    for worker in workers.results.iter().take(n - 1) {
        let result = worker
            .recv()
            .map_err(|_| anyhow::anyhow!("a sampling thread stopped"))?;
        trajectories.push(result?);
    }
    Ok(trajectories)
}

/// A request to a sampling thread: play this episode with this policy.
struct Job {
    seed: u64,
    episode: u64,
    policy: Arc<PolicySnapshot>,
}

/// Threads that each own an emulator and play the episodes they are sent.
struct Workers {
    jobs: Vec<Sender<Job>>,
    results: Vec<Receiver<Result<Trajectory>>>,
}

impl Workers {
    fn start<'scope, E: Environment>(
        scope: &'scope std::thread::Scope<'scope, '_>,
        make_env: &'scope (dyn Fn() -> Result<E, EnvError> + Sync),
        count: usize,
    ) -> Self {
        let (mut jobs, mut results) = (Vec::new(), Vec::new());
        let (ready_tx, ready_rx) = channel::<()>();
        for _ in 0..count {
            let (job_tx, job_rx) = channel::<Job>();
            let (result_tx, result_rx) = channel();
            let ready_tx = ready_tx.clone();
            scope.spawn(move || {
                // The emulator is made on the thread that uses it (ALE is not Send).
                let mut env = make_env();
                let _ = ready_tx.send(());
                drop(ready_tx);
                for job in job_rx {
                    let result = match &mut env {
                        Ok(env) => play_episode(job.seed, job.episode, env, &job.policy)
                            .map_err(Into::into),
                        Err(e) => Err(anyhow::anyhow!("could not start an emulator: {e}")),
                    };
                    if result_tx.send(result).is_err() {
                        return;
                    }
                }
            });
            jobs.push(job_tx);
            results.push(result_rx);
        }
        // Each worker says when its emulator is made (or failed to be: the error comes with
        // its first result).
        drop(ready_tx);
        for _ in 0..count {
            if ready_rx.recv().is_err() {
                break; // a worker died before its emulator was made
            }
        }
        Self { jobs, results }
    }
}

/// A few games with the current policy, sampled and greedy, appended to `evaluations.csv`.
fn evaluate_during_training<B: AutodiffBackend>(
    agent: &Agent<B>,
    config: &TrainingConfig,
    counters: &Counters,
    log: &mut CsvLog<EvaluationRecord>,
) -> Result<()> {
    for (choice, name) in [
        (ActionChoice::Sample, "sampled"),
        (ActionChoice::Greedy, "greedy"),
    ] {
        let seed = config.seed ^ counters.episodes.rotate_left(32);
        let e = evaluate(
            agent.snapshot(),
            config.eval_games,
            seed,
            choice,
            config.trajectories_per_update,
        )?;
        log.append(&EvaluationRecord {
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
        })?;
    }
    Ok(())
}

fn save_checkpoint<B: AutodiffBackend>(
    out: &Path,
    agent: &Agent<B>,
    counters: &Counters,
) -> Result<()> {
    checkpoint::save(&out.join(CHECKPOINTS_DIR), agent, counters)?;
    agent.inference_policy().save(&out.join(MODEL_STEM))?;
    Ok(())
}

/// Files a run writes in its directory.
fn run_files(out: &Path) -> [PathBuf; 6] {
    [
        out.join(CONFIG_FILE),
        out.join(METRICS_FILE),
        out.join(EVALUATIONS_FILE),
        out.join(CHECKPOINTS_DIR),
        out.join(format!("{MODEL_STEM}.mpk")),
        out.join(format!("{MODEL_STEM}.json")),
    ]
}

/// Whether `out` holds (part of) a run.
pub fn holds_run(out: &Path) -> bool {
    run_files(out).iter().any(|p| p.exists())
}

/// Makes `out` ready for `config` under `mode`; returns the agent and counters to start from.
fn prepare_run_dir<B: AutodiffBackend>(
    out: &Path,
    config: &TrainingConfig,
    mode: StartMode,
    fresh: Agent<B>,
    device: &B::Device,
) -> Result<(Agent<B>, Counters)> {
    let config_path = out.join(CONFIG_FILE);
    match mode {
        StartMode::New if holds_run(out) => bail!(
            "{} already holds a run: pass --resume to continue it, --force to delete it and \
             start over, or --out to write elsewhere",
            out.display()
        ),
        StartMode::Force => {
            for path in run_files(out) {
                if path.is_dir() {
                    std::fs::remove_dir_all(&path)
                } else if path.exists() {
                    std::fs::remove_file(&path)
                } else {
                    Ok(())
                }
                .with_context(|| format!("could not remove {}", path.display()))?;
            }
        }
        StartMode::Resume if config_path.exists() => {
            let saved = TrainingConfig::read(&config_path)?;
            // Only the number of episodes may change: anything else would make a different run.
            let comparable = TrainingConfig {
                episodes: config.episodes,
                ..saved.clone()
            };
            if &comparable != config {
                bail!(
                    "{} was started with other hyperparameters than these; resume it with the \
                     same settings (only the number of episodes may change), or use --force to \
                     start over.\n  saved: {}\n  given: {}",
                    out.display(),
                    compact(&saved),
                    compact(config)
                );
            }
            let mut agent = fresh;
            if let Some(counters) =
                checkpoint::load_latest(&out.join(CHECKPOINTS_DIR), &mut agent, device)?
            {
                // The number of episodes may have changed.
                write_atomically(&config_path, config.to_string().as_bytes())?;
                return Ok((agent, counters));
            }
            // A run that stopped before its first checkpoint starts again from scratch.
            return start(out, config, agent);
        }
        _ => {}
    }
    start(out, config, fresh)
}

fn start<B: AutodiffBackend>(
    out: &Path,
    config: &TrainingConfig,
    fresh: Agent<B>,
) -> Result<(Agent<B>, Counters)> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("could not create the run directory {}", out.display()))?;
    write_atomically(&out.join(CONFIG_FILE), config.to_string().as_bytes())?;
    Ok((fresh, Counters::default()))
}

fn compact(config: &TrainingConfig) -> String {
    serde_json::to_string(config).unwrap_or_default()
}
