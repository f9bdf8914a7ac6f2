//! Every backend this build has trains for real, on both gradient paths (written out, and by
//! Burn's autodiff on the backend): each learns the lights, and the first updates of one seeded
//! run give the same weights on all of them, to float rounding.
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
use pixel_perfect::config::{GradientPath, TrainingConfig};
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

/// The backend's outcomes on each gradient path.
fn run_backend<B: AutodiffBackend>(name: &str, device: B::Device) -> Vec<Outcome> {
    [GradientPath::Written, GradientPath::Autodiff]
        .into_iter()
        .map(|path| run_path::<B>(format!("{name}, {path:?}"), path, &device))
        .collect()
}

fn run_path<B: AutodiffBackend>(name: String, path: GradientPath, device: &B::Device) -> Outcome {
    let device = device.clone();
    let dir = tempfile::tempdir().unwrap();
    let config = TrainingConfig::new()
        .with_learning_rate(1e-2)
        .with_hidden_size(16)
        .with_gamma(0.0)
        .with_gradient(path)
        .with_seed(7);
    let short = dir.path().join("short");
    train_on::<B>(&config.clone().with_episodes(3), &short, &device);
    let long = dir.path().join("long");
    train_on::<B>(
        &config.with_episodes(150).with_checkpoint_every(150),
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
        end: mean(&rows[130..]),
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
    let reference = &outcomes[0];
    for outcome in &outcomes {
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
            "{}'s weights after 3 updates differ from ndarray's written path's by up to {worst:e} \
             (relative)",
            outcome.name
        );
    }
}
