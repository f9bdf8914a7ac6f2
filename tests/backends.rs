//! Every backend this build has trains for real, with REINFORCE and with PPO, on both gradient
//! paths (written out, and by Burn's autodiff on the backend): each learns the lights, and the
//! first updates of one seeded run give the same weights on all of them, to float rounding.
//!
//! `cargo test --release --test backends` runs `ndarray`. With `--features flex,wgpu` the
//! same test also runs `flex` and `wgpu` (which needs a Vulkan driver: on a machine without a
//! GPU, Mesa's software one, lavapipe, from Debian's `mesa-vulkan-drivers`); `.ci/run` does so
//! for `flex`. With `--features tch` it also runs LibTorch on the CPU (README.md, Backends, says
//! how to get a LibTorch).

mod common;

use std::path::Path;
use std::sync::atomic::AtomicBool;

use burn::backend::{Autodiff, NdArray};
use burn::tensor::backend::AutodiffBackend;
use common::{metrics, Lights};
use pixel_perfect::config::{Algorithm, GradientPath, TrainingConfig};
use pixel_perfect::progress::ProgressBoard;
use pixel_perfect::run_dir::StartMode;
use pixel_perfect::train::train;

/// Trains `config` on the lights with backend `B` into `out`.
fn train_on<B: AutodiffBackend>(config: &TrainingConfig, out: &Path, device: &B::Device) {
    let mut progress = ProgressBoard::plain().agent("backend", 0, config.episodes);
    train::<B, Lights>(
        config,
        &|| Ok(Lights::new()),
        out,
        StartMode::New,
        &mut progress,
        &AtomicBool::new(false),
        device,
    )
    .unwrap();
}

/// The saved policy's parameters, read back on the CPU.
fn weights(run: &Path) -> Vec<f32> {
    let policy = model::Policy::<NdArray>::load(&run.join("model.mpk"), &Default::default())
        .expect("the run saved its policy");
    [policy.hidden.weight.val(), policy.output.weight.val()]
        .into_iter()
        .flat_map(|t| t.into_data().convert::<f32>().to_vec::<f32>().unwrap())
        .chain(
            [&policy.hidden.bias, &policy.output.bias]
                .into_iter()
                .flat_map(|b| {
                    b.as_ref()
                        .unwrap()
                        .val()
                        .into_data()
                        .to_vec::<f32>()
                        .unwrap()
                }),
        )
        .collect()
}

/// What one backend gave: the weights after the first updates, and the lights' reward at the
/// start and at the end of a longer run.
struct Outcome {
    name: String,
    first_updates: Vec<f32>,
    start: f32,
    end: f32,
}

/// The backend's outcomes for each algorithm on each gradient path, in the order of
/// [`reference_index`]'s.
fn run_backend<B: AutodiffBackend>(name: &str, device: B::Device) -> Vec<Outcome> {
    let mut outcomes = Vec::new();
    for algorithm in ALGORITHMS {
        for path in [GradientPath::Written, GradientPath::Autodiff] {
            let name = format!("{name}, {algorithm:?}, {path:?}");
            outcomes.push(run_path::<B>(name, algorithm, path, &device));
        }
    }
    outcomes
}

const ALGORITHMS: [Algorithm; 2] = [Algorithm::Reinforce, Algorithm::Ppo];

/// Where, in a backend's outcomes, ndarray's written path of the same algorithm is.
fn reference_index(outcome: usize) -> usize {
    outcome % (2 * ALGORITHMS.len()) / 2 * 2
}

fn run_path<B: AutodiffBackend>(
    name: String,
    algorithm: Algorithm,
    path: GradientPath,
    device: &B::Device,
) -> Outcome {
    let device = device.clone();
    let dir = tempfile::tempdir().unwrap();
    let config = TrainingConfig::new()
        .with_algorithm(algorithm)
        .with_learning_rate(1e-2)
        .with_hidden_size(16)
        .with_gradient(path)
        .with_seed(7);
    // REINFORCE an update per episode; PPO an update per 4 x 32 steps (the first 4 episodes),
    // 4 epochs of 4 minibatches each.
    let (config, short_episodes, long_episodes) = match algorithm {
        Algorithm::Reinforce => (config.with_gamma(0.0), 3, 150),
        _ => (
            config
                .with_gamma(0.5)
                .with_num_envs(4)
                .with_rollout_steps(32)
                .with_normalize_advantages(true)
                .with_max_grad_norm(Some(0.5)),
            4,
            200,
        ),
    };
    let short = dir.path().join("short");
    train_on::<B>(
        &config.clone().with_episodes(short_episodes),
        &short,
        &device,
    );
    let long = dir.path().join("long");
    train_on::<B>(
        &config
            .with_episodes(long_episodes)
            .with_checkpoint_every(long_episodes),
        &long,
        &device,
    );
    let rows = metrics(&long);
    let mean = |rows: &[pixel_perfect::metrics::EpisodeRecord]| {
        rows.iter().map(|r| r.total_reward).sum::<f32>() / rows.len() as f32
    };
    Outcome {
        name,
        first_updates: weights(&short),
        start: mean(&rows[..20]),
        end: mean(&rows[rows.len() - 20..]),
    }
}

#[test]
fn every_backend_built_learns_the_lights_and_agrees_on_the_first_updates() {
    #[cfg_attr(
        not(any(feature = "flex", feature = "wgpu", feature = "tch")),
        allow(unused_mut)
    )]
    let mut outcomes = run_backend::<Autodiff<NdArray>>("ndarray", Default::default());
    #[cfg(feature = "flex")]
    outcomes.extend(run_backend::<Autodiff<burn::backend::Flex>>(
        "flex",
        Default::default(),
    ));
    #[cfg(feature = "wgpu")]
    outcomes.extend(run_backend::<Autodiff<burn::backend::Wgpu>>(
        "wgpu",
        Default::default(),
    ));
    #[cfg(feature = "tch")]
    outcomes.extend(run_backend::<Autodiff<burn::backend::LibTorch>>(
        "tch",
        burn::backend::libtorch::LibTorchDevice::Cpu,
    ));
    for (i, outcome) in outcomes.iter().enumerate() {
        let reference = &outcomes[reference_index(i)];
        eprintln!(
            "{}: lights reward {:.1} over the first 20 episodes, {:.1} over the last 20",
            outcome.name, outcome.start, outcome.end
        );
        // Random play scores about 0, the best policy 20.
        assert!(
            outcome.end > 16.0,
            "{} did not learn the lights: {:.1} over the last 20 episodes",
            outcome.name,
            outcome.end
        );
        assert_eq!(outcome.first_updates.len(), reference.first_updates.len());
        let worst = outcome
            .first_updates
            .iter()
            .zip(&reference.first_updates)
            .map(|(a, b)| (a - b).abs() / b.abs().max(1e-3))
            .fold(0.0f32, f32::max);
        assert!(
            worst < 1e-3,
            "{}'s weights after its first updates differ from ndarray's written path's ({}) by up \
             to {worst:e} (relative)",
            outcome.name,
            reference.name
        );
    }
}
