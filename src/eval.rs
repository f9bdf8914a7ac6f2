//! Evaluation: how often a trained policy wins whole games of Pong.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use model::PolicySnapshot;
use pong_env::{ActionSet, ObservationKind, Pong, PongConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::TrainingConfig;
use crate::run_dir::CONFIG_FILE;

use crate::rollout::{episode_seeds, sample_trajectory, ActionChoice, Keep};

/// How the emulator plays besides the policy: an agent is evaluated under the rules it was
/// trained with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GameRules {
    /// Emulator frames per step.
    pub frameskip: u32,
    /// Probability that the emulator repeats the previous action on a frame.
    pub sticky_action_probability: f32,
}

impl Default for GameRules {
    /// `ALE/Pong-v5`'s, the paper's.
    fn default() -> Self {
        let pong = PongConfig::default();
        Self {
            frameskip: pong.frameskip,
            sticky_action_probability: pong.sticky_action_probability,
        }
    }
}

impl GameRules {
    /// The rules a run with `config` trains under.
    pub fn of(config: &TrainingConfig) -> Self {
        Self {
            frameskip: config.frameskip,
            sticky_action_probability: config.sticky_action_probability,
        }
    }

    /// The rules the model at `path` (a record or a run directory, as `eval --model` takes)
    /// was trained under, from the run's `config.json`: beside the record, or two folders up
    /// for a checkpoint's. `None` when there is no such file (a record copied elsewhere).
    pub fn of_model(path: &Path) -> Result<Option<(Self, PathBuf)>> {
        let folder = if path.is_dir() {
            path
        } else {
            path.parent().unwrap_or(Path::new("."))
        };
        let candidates = [
            folder.join(CONFIG_FILE),
            folder.join("../..").join(CONFIG_FILE),
        ];
        for candidate in candidates {
            if candidate.is_file() {
                let config = TrainingConfig::read(&candidate)?;
                return Ok(Some((Self::of(&config), candidate)));
            }
        }
        Ok(None)
    }
}

/// What `eval` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// The rules the games were played under.
    #[serde(flatten)]
    pub rules: GameRules,
    pub games: u64,
    /// Games where the agent reached 21 points.
    pub wins: u64,
    /// Games where the computer reached 21 points.
    pub losses: u64,
    pub win_rate: f64,
    /// 95% Wilson score interval of the win rate.
    pub win_rate_low: f64,
    pub win_rate_high: f64,
    pub mean_points_for: f64,
    pub mean_points_against: f64,
    /// Emulator frames played.
    pub frames: u64,
}

/// The 95% Wilson score interval of `successes` out of `n`.
pub fn wilson_interval(successes: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    const Z: f64 = 1.959_963_984_540_054;
    let n = n as f64;
    let p = successes as f64 / n;
    let z2 = Z * Z;
    let denominator = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denominator;
    let half = Z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denominator;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The action set a policy with `num_actions` outputs plays with.
pub fn action_set_for(num_actions: usize) -> Result<ActionSet> {
    [ActionSet::Paper, ActionSet::Minimal]
        .into_iter()
        .find(|set| set.ale_actions().len() == num_actions)
        .with_context(|| {
            format!(
                "the policy has {num_actions} actions; Pong is played with 2 (the paper's) or 6"
            )
        })
}

/// What a policy with `inputs` inputs was trained to see.
pub fn observation_for(inputs: usize) -> Result<ObservationKind> {
    [ObservationKind::Frame, ObservationKind::Difference]
        .into_iter()
        .find(|kind| kind.size() == inputs)
        .with_context(|| {
            format!("the policy has {inputs} inputs; Pong's observations have 6400 (a frame) or 12800 (a frame difference)")
        })
}

/// Plays `games` whole games with `policy` under `rules` on `threads` emulators (one per
/// thread). Game `i` is seeded from `seed` and `i` alone, so the result does not depend on the
/// thread count.
pub fn evaluate(
    policy: &PolicySnapshot,
    rules: GameRules,
    games: u64,
    seed: u64,
    choice: ActionChoice,
    threads: usize,
) -> Result<Evaluation> {
    let config = PongConfig {
        frameskip: rules.frameskip,
        sticky_action_probability: rules.sticky_action_probability,
        action_set: action_set_for(policy.num_actions())?,
        observation: observation_for(policy.input_size())?,
        ..PongConfig::default()
    };
    let next = AtomicU64::new(0);
    let outcomes = Mutex::new(Vec::with_capacity(games as usize));
    std::thread::scope(|scope| -> Result<()> {
        let workers: Vec<_> = (0..threads.clamp(1, games.max(1) as usize))
            .map(|_| {
                scope.spawn(|| -> Result<()> {
                    let mut env = Pong::new(config.clone())?;
                    loop {
                        let game = next.fetch_add(1, Ordering::Relaxed);
                        if game >= games {
                            return Ok(());
                        }
                        let (sampling_seed, env_seed) = episode_seeds(seed, game);
                        let mut rng = ChaCha8Rng::seed_from_u64(sampling_seed);
                        let t = sample_trajectory(
                            &mut env,
                            policy,
                            choice,
                            &mut rng,
                            Some(env_seed),
                            Keep::Outcome,
                        )?;
                        outcomes.lock().expect("no panics").push((
                            t.info.agent_points,
                            t.info.computer_points,
                            t.info.episode_frames,
                        ));
                    }
                })
            })
            .collect();
        for worker in workers {
            worker.join().expect("evaluation worker panicked")?;
        }
        Ok(())
    })?;
    let outcomes = outcomes.into_inner().expect("no panics");
    let wins = outcomes.iter().filter(|o| o.0 >= 21).count() as u64;
    let losses = outcomes.iter().filter(|o| o.1 >= 21).count() as u64;
    let n = games.max(1) as f64;
    let (low, high) = wilson_interval(wins, games);
    Ok(Evaluation {
        rules,
        games,
        wins,
        losses,
        win_rate: wins as f64 / n,
        win_rate_low: low,
        win_rate_high: high,
        mean_points_for: outcomes.iter().map(|o| o.0 as f64).sum::<f64>() / n,
        mean_points_against: outcomes.iter().map(|o| o.1 as f64).sum::<f64>() / n,
        frames: outcomes.iter().map(|o| o.2).sum(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_by_hand() {
        // 95 of 100: p = 0.95, z = 1.96: centre 0.9370, half-width 0.0454.
        let (low, high) = wilson_interval(95, 100);
        assert!(
            (low - 0.8882).abs() < 1e-3 && (high - 0.9785).abs() < 1e-3,
            "{low} {high}"
        );
        // 0 of 10: [0, z^2 / (n + z^2)] = [0, 0.2775].
        let (low, high) = wilson_interval(0, 10);
        assert!(low == 0.0 && (high - 0.2775).abs() < 1e-3, "{high}");
        let (low, high) = wilson_interval(10, 10);
        assert!((low - 0.7225).abs() < 1e-3 && (high - 1.0).abs() < 1e-12);
    }
}
