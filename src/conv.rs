//! The convolutional network for every algorithm: its config from the observation's size, its
//! input from the observations' pixels, and [`ConvSampler`], a copy of it on the backend that
//! plays A2C and PPO's rollouts (a batch of each thread's emulators at a time), REINFORCE's
//! episodes and evaluation's games (one observation at a time).

use anyhow::{bail, Result};
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::backend::Backend;
use burn::tensor::Tensor;
use model::{Activations, ConvPolicy, ConvPolicyConfig};
use pong_env::Observation;

use crate::play::{ActorCriticPolicy, GamePolicy};

/// Images in an observation: the Atari papers' four.
const FRAMES: usize = 4;

/// The network for observations of `inputs` pixels (four square images) and `actions`
/// actions, with `hidden_size` units after the convolutions.
pub fn network_config(
    inputs: usize,
    actions: usize,
    hidden_size: usize,
) -> Result<ConvPolicyConfig> {
    let side = ((inputs / FRAMES) as f64).sqrt().round() as usize;
    if FRAMES * side * side != inputs {
        bail!(
            "network = conv takes observations of {FRAMES} square images; this environment's \
             have {inputs} inputs (observation = atari gives {FRAMES} x 84 x 84)"
        );
    }
    let config = ConvPolicyConfig::new()
        .with_frames(FRAMES)
        .with_side(side)
        .with_hidden_size(hidden_size)
        .with_num_actions(actions);
    config.validate()?;
    Ok(config)
}

/// The observations' pixels as the network's `[batch, frames, side, side]` input.
pub fn pixels<'a, B: Backend>(
    config: &ConvPolicyConfig,
    observations: impl IntoIterator<Item = &'a Observation>,
    device: &B::Device,
) -> Tensor<B, 4> {
    let stacks: Vec<&[u8]> = observations.into_iter().map(Observation::pixels).collect();
    ConvPolicy::pixels(&stacks, config.frames, config.side, device)
}

/// A copy of the network without autodiff, on the backend, for the emulators' threads.
#[derive(Debug, Clone)]
pub struct ConvSampler<B: Backend> {
    network: ConvPolicy<B>,
    config: ConvPolicyConfig,
}

impl<B: Backend> ConvSampler<B> {
    pub fn new(network: ConvPolicy<B>) -> Self {
        let config = network.config();
        Self { network, config }
    }

    /// The network's sizes.
    pub fn config(&self) -> &ConvPolicyConfig {
        &self.config
    }

    pub fn network(&self) -> &ConvPolicy<B> {
        &self.network
    }
}

impl<B: Backend> ActorCriticPolicy for ConvSampler<B> {
    fn evaluate(&self, observations: &[&Observation], out: &mut [Activations], values: &mut [f32]) {
        let device = self.network.hidden.weight.device();
        let input = pixels(&self.config, observations.iter().copied(), &device);
        let (logits, value) = self.network.logits_and_values(input);
        let log_probabilities = read(log_softmax(logits, 1));
        let actions = self.config.num_actions;
        for (out, row) in out.iter_mut().zip(log_probabilities.chunks(actions)) {
            out.log_probabilities.clear();
            out.log_probabilities.extend_from_slice(row);
            out.probabilities.clear();
            out.probabilities.extend(row.iter().map(|l| l.exp()));
        }
        values.copy_from_slice(&read(value));
    }
}

/// One observation at a time: REINFORCE's episodes, evaluation's games and recordings.
impl<B: Backend> GamePolicy for ConvSampler<B> {
    fn num_actions(&self) -> usize {
        self.config.num_actions
    }

    fn input_size(&self) -> usize {
        self.config.frames * self.config.side * self.config.side
    }

    /// None: the update runs the network forward again, with autodiff.
    fn kept_hidden(&self) -> usize {
        0
    }

    fn forward(&self, observation: &Observation, _hidden: &mut [f32], probabilities: &mut [f32]) {
        let device = self.network.hidden.weight.device();
        let logits = self
            .network
            .logits(pixels(&self.config, [observation], &device));
        probabilities.copy_from_slice(&read(softmax(logits, 1)));
    }
}

fn read<B: Backend, const D: usize>(tensor: Tensor<B, D>) -> Vec<f32> {
    tensor
        .into_data()
        .convert::<f32>()
        .to_vec()
        .expect("converted to f32")
}
