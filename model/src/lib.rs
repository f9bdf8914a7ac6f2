//! The policy network of the Pixel Perfect paper as a Burn [`Module`]:
//! Linear(6400 -> 200), ReLU, Linear(200 -> 2), softmax.
//!
//! An observation is either a dense `[batch, inputs]` tensor of 0.0/1.0 values or, since only
//! a few dozen of Pong's 6,400 inputs are on, the list of its active inputs
//! ([`ActiveInputs`]); both give the same probabilities to float rounding. This crate knows
//! nothing of the emulator.
//!
//! Training does not run Burn's forward and backward per step. Actions are sampled from a
//! plain copy of the weights, [`PolicyWeights`] (`forward.rs`), which keeps each step's
//! activations; the gradient of the loss comes from backpropagation written out for the two
//! layers ([`PolicyWeights::accumulate_gradient`], `backward.rs`), and Burn's optimizer
//! applies it to this module. Burn's autodiff through [`Policy`] is the reference the tests
//! hold both to, to float rounding.
//!
//! [`ConvPolicy`] (`conv.rs`) is the Atari papers' convolutional network with a value head,
//! for stacked 84 x 84 images; it trains through Burn's autodiff.
//!
//! For actor-critic training (A2C, PPO) the policy gets a value head beside it, [`ActorCritic`]
//! (`actor_critic.rs`), with the written-out gradient of PPO's loss; the policy's own record is
//! unchanged, so a policy trained either way loads and plays alike.

mod actor_critic;
mod backward;
mod conv;
mod forward;
mod optim;
pub mod portable;
mod ppo_loss;
mod record;
mod reductions;
mod split;

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, relu, softmax};
use burn::tensor::IndexingUpdateOp;
use rand::{Rng, SeedableRng};

pub use actor_critic::{
    Activations, ActorCritic, ActorCriticConfig, ActorCriticGradient, ActorCriticWeights, Value,
    ValueGradient, ValueWeights,
};
pub use backward::{PolicyGradient, MAX_ACTIONS};
pub use conv::{ConvPolicy, ConvPolicyConfig};
pub use forward::{PolicyWeights, Scratch};
pub use optim::{InPlaceOptimizer, InPlaceRule};
pub use ppo_loss::{ppo_loss, PpoLoss, PpoSample, PpoTargets, PpoTerms};
pub use record::{record_stem, PolicyError};

/// Sizes of the policy; the defaults are the paper's.
#[derive(Config, Debug, PartialEq, Eq)]
pub struct PolicyConfig {
    /// Network inputs: the 80 x 80 preprocessed frame.
    #[config(default = 6400)]
    pub input_size: usize,
    /// Hidden ReLU units (the paper's agents 1-3: 200; agent 4: 300).
    #[config(default = 200)]
    pub hidden_size: usize,
    /// Actions: up and down.
    #[config(default = 2)]
    pub num_actions: usize,
}

impl PolicyConfig {
    /// A policy initialised like PyTorch's `Linear` default (weights and biases uniform in
    /// +-1/sqrt(fan_in)), drawn from `seed` so that a seed gives the same network on every backend.
    pub fn init<B: Backend>(&self, seed: u64, device: &B::Device) -> Policy<B> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        Policy {
            hidden: uniform_linear(self.input_size, self.hidden_size, &mut rng, device),
            output: uniform_linear(self.hidden_size, self.num_actions, &mut rng, device),
        }
    }

    /// Refuses sizes a network cannot have.
    pub fn validate(&self) -> Result<(), PolicyError> {
        if self.input_size == 0
            || self.hidden_size == 0
            || !(2..=MAX_ACTIONS).contains(&self.num_actions)
        {
            return Err(PolicyError::InvalidConfig(format!(
                "input_size and hidden_size must be positive and num_actions within 2..=18 \
                 (got {} inputs, {} hidden, {} actions)",
                self.input_size, self.hidden_size, self.num_actions
            )));
        }
        Ok(())
    }
}

fn uniform_linear<B: Backend>(
    fan_in: usize,
    fan_out: usize,
    rng: &mut impl Rng,
    device: &B::Device,
) -> Linear<B> {
    let bound = 1.0 / (fan_in as f32).sqrt();
    let mut draw =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-bound..bound)).collect() };
    let mut linear = LinearConfig::new(fan_in, fan_out).init(device);
    let weight = TensorData::new(draw(fan_in * fan_out), [fan_in, fan_out]);
    let bias = TensorData::new(draw(fan_out), [fan_out]);
    linear.weight = Param::from_tensor(Tensor::from_data(weight, device));
    linear.bias = Some(Param::from_tensor(Tensor::from_data(bias, device)));
    linear
}

/// The paper's policy network.
#[derive(Module, Debug)]
pub struct Policy<B: Backend> {
    /// Inputs to hidden units; its weight is `[input_size, hidden_size]`, a row per input.
    pub hidden: Linear<B>,
    /// Hidden units to action logits.
    pub output: Linear<B>,
}

/// `layer` applied to sparse observations `[batch, inputs]`: the sum of the weight rows of
/// each observation's active inputs, plus the bias.
pub fn linear_sparse<B: Backend>(
    layer: &Linear<B>,
    observations: &ActiveInputs<B>,
) -> Tensor<B, 2> {
    let weight = layer.weight.val();
    let [_, outputs] = weight.dims();
    let device = weight.device();
    let gathered = weight.select(0, observations.inputs.clone());
    let summed = Tensor::zeros([observations.batch_size, outputs], &device).select_assign(
        0,
        observations.rows.clone(),
        gathered,
        IndexingUpdateOp::Add,
    );
    match &layer.bias {
        Some(bias) => summed + bias.val().unsqueeze_dim(0),
        None => summed,
    }
}

/// A batch of observations in their sparse form, ready for [`Policy::logits_sparse`].
#[derive(Debug, Clone)]
pub struct ActiveInputs<B: Backend> {
    /// The active inputs of all observations, one after another.
    inputs: Tensor<B, 1, Int>,
    /// For each entry of `inputs`, the observation (row of the batch) it belongs to.
    rows: Tensor<B, 1, Int>,
    batch_size: usize,
}

impl<B: Backend> ActiveInputs<B> {
    /// Packs observations given as lists of active input indices.
    pub fn new<'a>(observations: impl IntoIterator<Item = &'a [u32]>, device: &B::Device) -> Self {
        let mut inputs = Vec::new();
        let mut rows = Vec::new();
        let mut batch_size = 0;
        for (row, active) in observations.into_iter().enumerate() {
            inputs.extend(active.iter().map(|&i| i as i64));
            rows.extend(std::iter::repeat_n(row as i64, active.len()));
            batch_size = row + 1;
        }
        let n = inputs.len();
        Self {
            inputs: Tensor::from_data(TensorData::new(inputs, [n]), device),
            rows: Tensor::from_data(TensorData::new(rows, [n]), device),
            batch_size,
        }
    }

    /// Number of observations.
    pub fn batch_size(&self) -> usize {
        self.batch_size
    }
}

impl<B: Backend> Policy<B> {
    /// The sizes this network has.
    pub fn config(&self) -> PolicyConfig {
        let [input_size, hidden_size] = self.hidden.weight.dims();
        let [_, num_actions] = self.output.weight.dims();
        PolicyConfig {
            input_size,
            hidden_size,
            num_actions,
        }
    }

    /// Action logits of dense observations `[batch, input_size]`.
    pub fn logits(&self, observations: Tensor<B, 2>) -> Tensor<B, 2> {
        self.output.forward(relu(self.hidden.forward(observations)))
    }

    /// Action logits of sparse observations: the first layer sums the weight rows of the
    /// active inputs instead of multiplying by a vector that is almost all zeros.
    pub fn logits_sparse(&self, observations: &ActiveInputs<B>) -> Tensor<B, 2> {
        self.output
            .forward(relu(linear_sparse(&self.hidden, observations)))
    }

    /// Action probabilities of dense observations.
    pub fn probabilities(&self, observations: Tensor<B, 2>) -> Tensor<B, 2> {
        softmax(self.logits(observations), 1)
    }

    /// Action log-probabilities of dense observations.
    pub fn log_probabilities(&self, observations: Tensor<B, 2>) -> Tensor<B, 2> {
        log_softmax(self.logits(observations), 1)
    }

    /// Action probabilities of sparse observations.
    pub fn probabilities_sparse(&self, observations: &ActiveInputs<B>) -> Tensor<B, 2> {
        softmax(self.logits_sparse(observations), 1)
    }

    /// Action log-probabilities of sparse observations.
    pub fn log_probabilities_sparse(&self, observations: &ActiveInputs<B>) -> Tensor<B, 2> {
        log_softmax(self.logits_sparse(observations), 1)
    }

    /// Action probabilities of one observation given by its active inputs.
    pub fn action_probabilities(&self, active: &[u32]) -> Vec<f32> {
        let device = self.hidden.weight.device();
        let batch = ActiveInputs::new([active], &device);
        self.probabilities_sparse(&batch)
            .into_data()
            .convert::<f32>()
            .to_vec()
            .expect("converted to f32")
    }
}

#[cfg(test)]
mod tests;
