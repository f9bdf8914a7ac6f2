//! The training loop end to end: it learns an environment with a known best policy, and a
//! resumed run writes exactly the metrics of an uninterrupted one.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use burn::backend::{Autodiff, NdArray};
use pixel_perfect::config::TrainingConfig;
use pixel_perfect::metrics::{read_metrics, EpisodeRecord};
use pixel_perfect::progress::ProgressBoard;
use pixel_perfect::train::{train, StartMode};
use pong_env::{EnvError, Environment, Info, Observation, Pong, Step};
use rand::{Rng, SeedableRng};

type B = Autodiff<NdArray>;

/// Each step shows one of two lights; the right action is the light's index (+1, else -1).
/// The best policy scores `LENGTH` per episode, a random one 0 on average.
struct Lights {
    rng: rand_chacha::ChaCha8Rng,
    light: u32,
    t: u64,
}

const LENGTH: u64 = 20;

impl Lights {
    fn new() -> Self {
        Self {
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(0),
            light: 0,
            t: 0,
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
        Ok((self.observe(), Info::default()))
    }
    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        if action >= 2 {
            return Err(EnvError::InvalidAction {
                action,
                num_actions: 2,
            });
        }
        let reward = if action as u32 == self.light {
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

fn run(config: &TrainingConfig, env: &mut impl Environment, out: &Path, mode: StartMode) {
    let mut progress = ProgressBoard::plain().agent("test", 0, config.episodes);
    train::<B>(
        config,
        env,
        out,
        mode,
        &mut progress,
        &AtomicBool::new(false),
        &Default::default(),
    )
    .unwrap();
}

#[test]
fn learns_an_environment_with_a_known_best_policy() {
    let dir = tempfile::tempdir().unwrap();
    let config = TrainingConfig::new()
        .with_episodes(150)
        .with_learning_rate(1e-2)
        .with_hidden_size(16)
        .with_gamma(0.0)
        .with_checkpoint_every(50);
    run(&config, &mut Lights::new(), dir.path(), StartMode::New);
    let rows = read_metrics(&dir.path().join("metrics.csv")).unwrap();
    assert_eq!(rows.len(), 150);
    let mean = |rows: &[EpisodeRecord]| {
        rows.iter().map(|r| r.total_reward).sum::<f32>() / rows.len() as f32
    };
    let (first, last) = (mean(&rows[..20]), mean(&rows[130..]));
    // Random play scores about 0; the best policy scores 20.
    assert!(first < 8.0, "started too well: {first}");
    assert!(
        last > 16.0,
        "did not learn: mean of the last 20 episodes {last}"
    );
}

fn without_wall_clock(rows: Vec<EpisodeRecord>) -> Vec<EpisodeRecord> {
    rows.into_iter()
        .map(|r| EpisodeRecord {
            wall_clock_s: 0.0,
            ..r
        })
        .collect()
}

#[test]
fn a_resumed_pong_run_writes_the_metrics_of_an_uninterrupted_one() {
    let config = TrainingConfig::new()
        .with_episodes(6)
        .with_max_steps(Some(120))
        .with_checkpoint_every(2)
        .with_seed(5);
    let pong = || Pong::new(config.pong()).unwrap();

    let whole = tempfile::tempdir().unwrap();
    run(&config, &mut pong(), whole.path(), StartMode::New);
    let expected = without_wall_clock(read_metrics(&whole.path().join("metrics.csv")).unwrap());
    assert_eq!(expected.len(), 6);

    // Stop after 5 episodes, then lose the last checkpoint (as a crash between the metrics row
    // and the checkpoint would): the resumed run goes back to episode 4 and replays 5 and 6.
    let parts = tempfile::tempdir().unwrap();
    run(
        &config.clone().with_episodes(5),
        &mut pong(),
        parts.path(),
        StartMode::New,
    );
    std::fs::remove_dir_all(parts.path().join("checkpoints/episode-00000005")).unwrap();
    assert_eq!(
        read_metrics(&parts.path().join("metrics.csv"))
            .unwrap()
            .len(),
        5
    );
    run(&config, &mut pong(), parts.path(), StartMode::Resume);
    let resumed = without_wall_clock(read_metrics(&parts.path().join("metrics.csv")).unwrap());
    assert_eq!(resumed, expected);

    // The final models agree too, weight for weight.
    let load = |dir: &Path| {
        model::Policy::<NdArray>::load(dir, &Default::default())
            .unwrap()
            .snapshot()
    };
    assert_eq!(load(whole.path()), load(parts.path()));
}
