//! The training loop: the paper's Algorithm 1, with the bookkeeping that makes a run
//! resumable (metrics, checkpoints, stop requests) around it.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use burn::config::Config;
use burn::tensor::backend::AutodiffBackend;
use model::PolicyConfig;
use pong_env::Environment;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::{self, Counters};
use crate::config::TrainingConfig;
use crate::files::{write_atomically, RunLock};
use crate::metrics::{EpisodeRecord, MetricsWriter};
use crate::progress::AgentProgress;
use crate::reinforce::{advantages, reward_to_go, sample_trajectory, ActionChoice, Agent, Keep};

/// File names inside a run directory.
pub const CONFIG_FILE: &str = "config.json";
pub const METRICS_FILE: &str = "metrics.csv";
pub const CHECKPOINTS_DIR: &str = "checkpoints";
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

/// Trains one agent in `env` into the run directory `out`, following Algorithm 1:
/// for each episode, sample a trajectory from the current policy, compute its reward-to-go,
/// subtract the baseline and take one gradient step on the summed loss.
pub fn train<B: AutodiffBackend>(
    config: &TrainingConfig,
    env: &mut impl Environment,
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
    let policy_config = PolicyConfig::new()
        .with_input_size(env.observation_size())
        .with_hidden_size(config.hidden_size)
        .with_num_actions(env.num_actions());
    let fresh = Agent::new(
        policy_config.init::<B>(config.seed, device),
        config.learning_rate,
    );
    let _lock = RunLock::acquire(out)?;
    let (mut agent, mut counters) = prepare_run_dir(out, config, mode, fresh, device)?;
    let mut metrics = MetricsWriter::open(&out.join(METRICS_FILE), counters.episodes)?;
    let started = Instant::now();
    let elapsed_before = counters.elapsed_s;
    let gamma = config.gamma as f32;

    while counters.episodes < config.episodes && !stop.load(Ordering::SeqCst) {
        let (sampling_seed, env_seed) = episode_seeds(config.seed, counters.episodes);
        let mut rng = ChaCha8Rng::seed_from_u64(sampling_seed);

        // Sample a trajectory tau = (s_0, a_0, r_1, ..., s_T) with the current policy.
        let trajectory = sample_trajectory(
            env,
            agent.snapshot(),
            ActionChoice::Sample,
            &mut rng,
            Some(env_seed),
            Keep::Trajectory,
        )?;
        // Reward-to-go R_t (Algorithm 2), minus the baseline b.
        let returns = reward_to_go(&trajectory.rewards, gamma);
        let advantages = advantages(&returns, config.baseline);
        // L = sum_t -log pi(a_t | s_t) (R_t - b); one Adam step on it.
        let loss = agent.update(&trajectory, &advantages).map_err(|e| {
            anyhow::anyhow!(
                "episode {}: {e}. Training stopped; the last good checkpoint is kept in {} \
                 (a smaller learning rate may help)",
                counters.episodes + 1,
                out.join(CHECKPOINTS_DIR).display()
            )
        })?;
        counters.episodes += 1;
        counters.total_frames += trajectory.info.episode_frames;
        counters.elapsed_s = elapsed_before + started.elapsed().as_secs_f64();
        let steps = trajectory.len() as u64;
        let record = EpisodeRecord {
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
        };
        metrics.append(&record)?;
        progress.episode(&record);

        let last = counters.episodes == config.episodes || stop.load(Ordering::SeqCst);
        if counters.episodes % config.checkpoint_every == 0 || last {
            metrics.sync()?;
            save_checkpoint(out, &agent, &counters)?;
        }
    }
    Ok(TrainingSummary {
        stopped: counters.episodes < config.episodes,
        counters,
        recent_reward: progress.mean_recent_reward(),
    })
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
fn run_files(out: &Path) -> [PathBuf; 5] {
    [
        out.join(CONFIG_FILE),
        out.join(METRICS_FILE),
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
            let saved = TrainingConfig::load(&config_path)
                .map_err(|e| anyhow::anyhow!("could not read {}: {e}", config_path.display()))?;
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
