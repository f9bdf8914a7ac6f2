//! What the integration tests share: a small environment with a known best policy, training
//! into a directory without a progress display, metrics compared without wall clock, and the
//! checkpoints a run holds.
#![allow(dead_code)] // each test crate uses its own part of this module

use std::path::Path;
use std::process::{Command, Output};
use std::sync::atomic::AtomicBool;

use burn::backend::{Autodiff, NdArray};
use pixel_perfect::config::TrainingConfig;
use pixel_perfect::metrics::{read_metrics, EpisodeRecord};
use pixel_perfect::progress::ProgressBoard;
use pixel_perfect::run_dir::StartMode;
use pixel_perfect::train::{train, StopRequest, TrainingSummary};
use pong_env::{EnvError, Environment, Info, Observation, Step};
use rand::{Rng, SeedableRng};

/// The backend the tests train on.
pub type B = Autodiff<NdArray>;

/// Each step shows one of two lights; the right action is the light's index (+1, else -1).
/// The best policy scores `LENGTH` per episode, a random one 0 on average.
pub struct Lights {
    rng: rand_chacha::ChaCha8Rng,
    light: u32,
    t: u64,
    /// Episodes started (resets).
    episodes: u64,
    /// From this many episodes on, every reward is NaN.
    nan_after: Option<u64>,
}

pub const LENGTH: u64 = 20;

impl Lights {
    pub fn new() -> Self {
        Self {
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(0),
            light: 0,
            t: 0,
            episodes: 0,
            nan_after: None,
        }
    }

    /// Lights whose rewards are NaN from episode `episodes + 1` on.
    pub fn poisoned_after(episodes: u64) -> Self {
        Self {
            nan_after: Some(episodes),
            ..Self::new()
        }
    }

    fn observe(&mut self) -> Observation {
        self.light = self.rng.random_range(0..2);
        Observation::from_active(vec![self.light], 2)
    }
}

impl Environment for Lights {
    fn reset(&mut self, seed: Option<u64>) -> Result<(Observation, Info), EnvError> {
        if let Some(seed) = seed {
            self.rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        }
        self.t = 0;
        self.episodes += 1;
        Ok((self.observe(), Info::default()))
    }
    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        if action >= 2 {
            return Err(EnvError::InvalidAction {
                action,
                num_actions: 2,
            });
        }
        let reward = if self.nan_after.is_some_and(|n| self.episodes > n) {
            f32::NAN
        } else if action as u32 == self.light {
            1.0
        } else {
            -1.0
        };
        self.t += 1;
        Ok(Step {
            observation: self.observe(),
            reward,
            terminated: self.t == LENGTH,
            truncated: false,
            info: Info {
                episode_steps: self.t,
                episode_frames: self.t,
                ..Info::default()
            },
        })
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn observation_size(&self) -> usize {
        2
    }
}

/// Side of [`PixelLights`]' images: the smallest the convolutional network takes.
pub const PIXEL_SIDE: usize = 36;

/// [`Lights`] seen as pixels, for the convolutional network: four dark 36 x 36 images with a
/// bright square in the left half for light 0, in the right half for light 1.
pub struct PixelLights(Lights);

impl PixelLights {
    pub fn new() -> Self {
        Self(Lights::new())
    }

    fn pixels(&self) -> Observation {
        let mut image = vec![10u8; PIXEL_SIDE * PIXEL_SIDE];
        let left = if self.0.light == 0 { 4 } else { 20 };
        for row in 12..24 {
            image[row * PIXEL_SIDE + left..row * PIXEL_SIDE + left + 12].fill(240);
        }
        Observation::from_pixels(image.repeat(4))
    }
}

impl Environment for PixelLights {
    fn reset(&mut self, seed: Option<u64>) -> Result<(Observation, Info), EnvError> {
        let (_, info) = self.0.reset(seed)?;
        Ok((self.pixels(), info))
    }
    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        let step = self.0.step(action)?;
        Ok(Step {
            observation: self.pixels(),
            ..step
        })
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn observation_size(&self) -> usize {
        4 * PIXEL_SIDE * PIXEL_SIDE
    }
}

/// Trains `config` in the environments `make_env` makes into `out`, with plain progress lines.
pub fn train_in<E: Environment>(
    config: &TrainingConfig,
    make_env: &(dyn Fn() -> Result<E, EnvError> + Sync),
    out: &Path,
    mode: StartMode,
) -> anyhow::Result<TrainingSummary> {
    train_until(config, make_env, out, mode, &AtomicBool::new(false))
}

/// [`train_in`], stopping when `stop` says so.
pub fn train_until<E: Environment>(
    config: &TrainingConfig,
    make_env: &(dyn Fn() -> Result<E, EnvError> + Sync),
    out: &Path,
    mode: StartMode,
    stop: &dyn StopRequest,
) -> anyhow::Result<TrainingSummary> {
    let mut progress = ProgressBoard::plain().agent("test", 0, config.episodes);
    train::<B, E>(
        config,
        make_env,
        out,
        mode,
        &mut progress,
        stop,
        &Default::default(),
    )
}

/// The weights of the convolutional network a run saved (its first convolution, hidden layer,
/// policy and value), as text to compare runs by.
pub fn conv_weights(run: &Path) -> String {
    let network = model::ConvPolicy::<NdArray>::load(run, &Default::default()).unwrap();
    let weights = |t: burn::tensor::TensorData| t.to_vec::<f32>().unwrap();
    format!(
        "{:?} {:?} {:?} {:?}",
        weights(network.conv1.weight.val().into_data()),
        weights(network.hidden.weight.val().into_data()),
        weights(network.actor.weight.val().into_data()),
        weights(network.critic.weight.val().into_data())
    )
}

/// The names in the run's `checkpoints/` folder, sorted (empty when there is none).
pub fn checkpoint_names(run: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(run.join("checkpoints"))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .collect();
    names.sort();
    names
}

/// The names of checkpoints of `episodes`, as a run writes them.
pub fn checkpoints_of(episodes: &[u64]) -> Vec<String> {
    episodes.iter().map(|e| format!("episode-{e:08}")).collect()
}

/// The rows with their wall clock zeroed: what two runs of the same seed must agree on.
pub fn without_wall_clock(rows: Vec<EpisodeRecord>) -> Vec<EpisodeRecord> {
    rows.into_iter()
        .map(|r| EpisodeRecord {
            wall_clock_s: 0.0,
            ..r
        })
        .collect()
}

/// A run's metrics.csv without wall clock (empty when it has none).
pub fn metrics(run: &Path) -> Vec<EpisodeRecord> {
    without_wall_clock(read_metrics(&run.join("metrics.csv")).unwrap_or_default())
}

/// Asserts that a resumed run went on from its checkpoint of episode `kept`: its first `kept`
/// rows are those it held before (`before`, read then), to the wall clock, which a run
/// started over, playing them again, would not give.
pub fn assert_resumed_from(run: &Path, before: &[EpisodeRecord], kept: u64) {
    let after = read_metrics(&run.join("metrics.csv")).unwrap();
    let kept = kept as usize;
    assert!(
        before.len() >= kept && after.len() >= kept,
        "{}: {kept} episodes checkpointed, {} rows before, {} after",
        run.display(),
        before.len(),
        after.len()
    );
    assert_eq!(
        after[..kept],
        before[..kept],
        "{}: the episodes of its checkpoint were played again",
        run.display()
    );
}

/// The episodes a run's metrics.csv holds (0 when it has none).
pub fn episodes_done(run: &Path) -> usize {
    read_metrics(&run.join("metrics.csv")).map_or(0, |r| r.len())
}

/// The episode of a run's newest checkpoint; 0 when it has none.
pub fn newest_checkpoint(run: &Path) -> u64 {
    checkpoint_names(run)
        .iter()
        .filter_map(|name| name.strip_prefix("episode-")?.parse().ok())
        .max()
        .unwrap_or(0)
}

/// A failure a user caused: non-zero exit, a message with each of `wanted`, no panic or
/// backtrace.
pub fn assert_user_error(output: &Output, wanted: &[&str]) {
    let text = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success(),
        "expected failure, got success: {text}"
    );
    assert!(
        !text.contains("panicked") && !text.contains("stack backtrace"),
        "{text}"
    );
    for w in wanted {
        assert!(text.contains(w), "expected {w:?} in: {text}");
    }
}

/// Asserts that a command of the program succeeded, showing what it printed if not.
pub fn assert_ok(output: &Output) {
    assert!(
        output.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Runs the program with `args` in `dir`, as a user would (no backtrace asked for).
pub fn pixel_perfect(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pixel-perfect"))
        .args(args)
        .current_dir(dir)
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("the binary runs")
}
