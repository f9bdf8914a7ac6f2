//! Every backend this build has trains for real, with REINFORCE and with PPO, on both gradient
//! paths (written out, and by Burn's autodiff on the backend): each learns the lights, and the
//! first updates of one seeded run give the same weights on all of them, to float rounding.
//! The convolutional network's first update, through Burn's autodiff and optimizer, is the same
//! on all of them too, with PPO and with REINFORCE.
//!
//! `cargo test --release --test backends` runs `ndarray`. With `--features flex,wgpu` the
//! same test also runs `flex` and `wgpu` (which needs a Vulkan driver: on a machine without a
//! GPU, Mesa's software one, lavapipe, from Debian's `mesa-vulkan-drivers`); `.ci/run` does so
//! for `flex`. With `--features tch` it also runs LibTorch on the CPU (docs/backends.md says
//! how to get a LibTorch).

mod common;

use std::path::Path;
use std::sync::atomic::AtomicBool;

use burn::backend::{Autodiff, NdArray};
use burn::tensor::backend::AutodiffBackend;
use common::{metrics, Lights, PixelLights};
use pixel_perfect::config::{Algorithm, GradientPath, Network, ObservationKind, TrainingConfig};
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

/// The convolutional network's first update through Burn's autodiff and Burn's Adam on
/// backend `B` (PPO: 4 emulators x 32 steps of the pixel lights, 4 epochs of 4 minibatches;
/// REINFORCE: one episode of 20 steps): the first convolution's, the policy's and the value's
/// weights after it, and the loss of the update.
fn conv_first_update<B: AutodiffBackend>(
    algorithm: Algorithm,
    device: &B::Device,
) -> (Vec<f32>, f32) {
    let dir = tempfile::tempdir().unwrap();
    let episodes = if algorithm == Algorithm::Reinforce {
        1
    } else {
        4
    };
    let config = TrainingConfig::new()
        .with_algorithm(algorithm)
        .with_network(Network::Conv)
        .with_observation(ObservationKind::Atari)
        .with_gradient(GradientPath::Autodiff)
        .with_learning_rate(2e-3)
        .with_hidden_size(16)
        .with_gamma(0.5)
        .with_num_envs(4)
        .with_rollout_steps(32)
        .with_normalize_advantages(true)
        .with_max_grad_norm(Some(0.5))
        .with_seed(7)
        .with_episodes(episodes);
    let mut progress = ProgressBoard::plain().agent("backend", 0, config.episodes);
    train::<B, PixelLights>(
        &config,
        &|| Ok(PixelLights::new()),
        dir.path(),
        StartMode::New,
        &mut progress,
        &AtomicBool::new(false),
        device,
    )
    .unwrap();
    let network = model::ConvPolicy::<NdArray>::load(dir.path(), &Default::default())
        .expect("the run saved its network");
    let weights = [network.conv1.weight.val().flatten::<1>(0, 3)]
        .into_iter()
        .chain([
            network.actor.weight.val().flatten::<1>(0, 1),
            network.critic.weight.val().flatten::<1>(0, 1),
        ])
        .flat_map(|t| t.into_data().convert::<f32>().to_vec::<f32>().unwrap())
        .collect();
    let loss = if algorithm == Algorithm::Reinforce {
        metrics(dir.path())[0].loss
    } else {
        let updates: Vec<pixel_perfect::metrics::UpdateRecord> =
            pixel_perfect::metrics::read_rows(&dir.path().join("updates.csv")).unwrap();
        updates[0].policy_loss + updates[0].value_loss
    };
    (weights, loss)
}

#[test]
fn the_convolutional_network_takes_the_same_first_update_on_every_backend() {
    for algorithm in [Algorithm::Ppo, Algorithm::Reinforce] {
        same_first_conv_update(algorithm);
    }
}

fn same_first_conv_update(algorithm: Algorithm) {
    let reference = conv_first_update::<Autodiff<NdArray>>(algorithm, &Default::default());
    #[cfg_attr(
        not(any(feature = "flex", feature = "wgpu", feature = "tch")),
        allow(unused_mut)
    )]
    let mut others: Vec<(&str, (Vec<f32>, f32))> = Vec::new();
    #[cfg(feature = "flex")]
    others.push((
        "flex",
        conv_first_update::<Autodiff<burn::backend::Flex>>(algorithm, &Default::default()),
    ));
    #[cfg(feature = "wgpu")]
    others.push((
        "wgpu",
        conv_first_update::<Autodiff<burn::backend::Wgpu>>(algorithm, &Default::default()),
    ));
    #[cfg(feature = "tch")]
    others.push((
        "tch",
        conv_first_update::<Autodiff<burn::backend::LibTorch>>(
            algorithm,
            &burn::backend::libtorch::LibTorchDevice::Cpu,
        ),
    ));
    // The update moved the network: its weights are not the initial ones.
    let initial = model::ConvPolicyConfig::new()
        .with_side(common::PIXEL_SIDE)
        .with_hidden_size(16)
        .init::<NdArray>(7, &Default::default());
    let w0 = initial
        .conv1
        .weight
        .val()
        .into_data()
        .to_vec::<f32>()
        .unwrap();
    let moved = reference
        .0
        .iter()
        .zip(&w0)
        .filter(|(w, w0)| w != w0)
        .count();
    assert!(
        moved > w0.len() / 2,
        "only {moved} of {} weights moved",
        w0.len()
    );
    for (name, (weights, loss)) in others {
        assert_eq!(weights.len(), reference.0.len());
        // Adam's first steps are about the learning rate times the sign of each gradient, so
        // the weights are compared against the step's size: a convolution summed in another
        // order may flip the sign of a gradient that is near 0, nothing more.
        let differences: Vec<f32> = weights
            .iter()
            .zip(&reference.0)
            .map(|(a, b)| (a - b).abs())
            .collect();
        let differ = differences.iter().filter(|&&d| d > 1e-4).count();
        let worst = differences.iter().fold(0.0f32, |m, &d| m.max(d));
        // A flipped sign moves a weight by at most twice Adam's step, 2 x 2e-3 a step.
        assert!(
            worst < 1.6e-2,
            "{name}, {algorithm:?}: a weight differs by {worst}"
        );
        eprintln!("{name}, {algorithm:?}: {differ} of {} weights differ from ndarray's by more than 1e-4, loss {loss} against {}", weights.len(), reference.1);
        assert!(
            differ * 100 <= weights.len(),
            "{name}'s convolutional network after its first {algorithm:?} update differs from \
             ndarray's in {differ} of {} weights",
            weights.len()
        );
        assert!(
            (loss - reference.1).abs() <= 1e-3 * reference.1.abs().max(1.0),
            "{name}'s first {algorithm:?} loss {loss} against ndarray's {}",
            reference.1
        );
    }
}
