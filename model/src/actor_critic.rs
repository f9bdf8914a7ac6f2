//! The policy with a learned state value V(s) beside it, for actor-critic training (A2C and
//! PPO): the [`Value`] head reads either its own hidden layer, Linear(inputs -> hidden), ReLU,
//! or the policy's hidden units, and ends in Linear(hidden -> 1).
//!
//! As for the policy alone, training runs no Burn forward or backward per step: the weights are
//! copied out ([`ActorCriticWeights`]), whose forward pass touches only the first-layer rows
//! of the active inputs, and the gradient of PPO's loss (the clipped surrogate, the value loss
//! with optional clipping, the entropy bonus, CleanRL's `ppo_atari.py`) is backpropagation
//! written out ([`ActorCriticWeights::accumulate_ppo_gradient`]). Burn's autodiff through
//! [`ActorCritic::forward`] on dense inputs is the reference the tests hold it to.
//!
//! The Burn module is here; the weights copied out and their forward pass are in `forward.rs`, one sample's
//! written-out gradient in `backward.rs` (a minibatch's, split over threads, in
//! `minibatch.rs`), and the gradient's buffer in `gradient.rs`.

mod backward;
mod forward;
mod gradient;
mod minibatch;

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::relu;
use rand::SeedableRng;

use crate::forward::values;
use crate::portable::Precision;
use crate::record::{read_record, record_bytes, write_atomically};
use crate::{linear_sparse, uniform_linear, ActiveInputs, Policy, PolicyConfig, PolicyError};

pub use forward::{Activations, ActorCriticWeights, ValueWeights};
pub use gradient::{ActorCriticGradient, ValueGradient};

/// Mixed into the run's seed for the value's initialisation, so that the policy part of an
/// actor-critic is the policy [`PolicyConfig::init`] gives for the same seed.
const VALUE_SEED: u64 = 0x7661_6c75_6568_6561;

/// Sizes of a policy with a value head.
#[derive(Config, Debug, PartialEq, Eq)]
pub struct ActorCriticConfig {
    pub policy: PolicyConfig,
    /// Hidden units of the value's own first layer; none: the value reads the policy's hidden
    /// units (a layer shared by both).
    #[config(default = "None")]
    pub value_hidden_size: Option<usize>,
}

impl ActorCriticConfig {
    /// The policy as [`PolicyConfig::init`] makes it from `seed`, and a value head initialised
    /// likewise (PyTorch's `Linear` default) from a seed derived from it.
    pub fn init<B: Backend>(&self, seed: u64, device: &B::Device) -> ActorCritic<B> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ VALUE_SEED);
        let input_size = self.policy.input_size;
        let hidden = self
            .value_hidden_size
            .map(|h| uniform_linear(input_size, h, &mut rng, device));
        let fan_in = self.value_hidden_size.unwrap_or(self.policy.hidden_size);
        ActorCritic {
            policy: self.policy.init(seed, device),
            value: Value {
                hidden,
                output: uniform_linear(fan_in, 1, &mut rng, device),
            },
        }
    }

    /// Refuses sizes a network cannot have.
    pub fn validate(&self) -> Result<(), PolicyError> {
        self.policy.validate()?;
        if self.value_hidden_size == Some(0) {
            return Err(PolicyError::InvalidConfig(
                "the value's own hidden layer must have at least one unit".into(),
            ));
        }
        Ok(())
    }
}

/// The value head: V(s) = w . h(s) + b, with h the value's own hidden layer or the policy's.
#[derive(Module, Debug)]
pub struct Value<B: Backend> {
    /// Its own first layer, `[input_size, hidden]`; none reads the policy's hidden units.
    pub hidden: Option<Linear<B>>,
    /// Hidden units to V(s), `[hidden, 1]`.
    pub output: Linear<B>,
}

/// The policy and its value head, trained together (they may share the policy's hidden layer).
#[derive(Module, Debug)]
pub struct ActorCritic<B: Backend> {
    pub policy: Policy<B>,
    pub value: Value<B>,
}

impl<B: Backend> ActorCritic<B> {
    /// The sizes of this network.
    pub fn config(&self) -> ActorCriticConfig {
        ActorCriticConfig {
            policy: self.policy.config(),
            value_hidden_size: self.value.hidden.as_ref().map(|l| l.weight.dims()[1]),
        }
    }

    /// Action logits `[batch, actions]` and values `[batch, 1]` of dense observations
    /// `[batch, input_size]`.
    pub fn forward(&self, observations: Tensor<B, 2>) -> (Tensor<B, 2>, Tensor<B, 2>) {
        let hidden = relu(self.policy.hidden.forward(observations.clone()));
        let logits = self.policy.output.forward(hidden.clone());
        let value_hidden = match &self.value.hidden {
            Some(layer) => relu(layer.forward(observations)),
            None => hidden,
        };
        (logits, self.value.output.forward(value_hidden))
    }

    /// [`ActorCritic::forward`] of sparse observations, the first layers summing the weight
    /// rows of the active inputs (what the autodiff path trains through).
    pub fn forward_sparse(&self, observations: &ActiveInputs<B>) -> (Tensor<B, 2>, Tensor<B, 2>) {
        let hidden = relu(linear_sparse(&self.policy.hidden, observations));
        let logits = self.policy.output.forward(hidden.clone());
        let value_hidden = match &self.value.hidden {
            Some(layer) => relu(linear_sparse(layer, observations)),
            None => hidden,
        };
        (logits, self.value.output.forward(value_hidden))
    }

    /// Copies the parameters out, for per-step sampling and the written-out gradient.
    pub fn weights(&self) -> ActorCriticWeights {
        ActorCriticWeights {
            policy: self.policy.weights(),
            value: self.value.weights(),
        }
    }
}

fn bias_values<B: Backend>(bias: &Option<burn::module::Param<Tensor<B, 1>>>, n: usize) -> Vec<f32> {
    match bias {
        Some(b) => values(b.val()),
        None => vec![0.0; n],
    }
}

impl<B: Backend> Value<B> {
    /// Copies the parameters out.
    pub fn weights(&self) -> ValueWeights {
        let (hidden_size, hidden_weight, hidden_bias) = match &self.hidden {
            Some(layer) => {
                let [_, h] = layer.weight.dims();
                (h, values(layer.weight.val()), bias_values(&layer.bias, h))
            }
            None => (0, Vec::new(), Vec::new()),
        };
        ValueWeights {
            hidden_size,
            hidden_weight,
            hidden_bias,
            output_weight: values(self.output.weight.val()),
            output_bias: bias_values(&self.output.bias, 1),
        }
    }

    /// The shapes of its parameters, to check a loaded record against.
    fn shapes(&self) -> Vec<Vec<usize>> {
        let mut shapes = Vec::new();
        let mut linear = |l: &Linear<B>| {
            shapes.push(l.weight.dims().to_vec());
            shapes.push(
                l.bias
                    .as_ref()
                    .map(|b| b.dims().to_vec())
                    .unwrap_or_default(),
            );
        };
        if let Some(l) = &self.hidden {
            linear(l);
        }
        linear(&self.output);
        shapes
    }

    /// Saves the value head as `path` (a `.mpk` record, Burn's named MessagePack), written
    /// under a temporary name and renamed.
    pub fn save(&self, path: &Path) -> Result<PathBuf, PolicyError> {
        self.save_as(path, Precision::F32)
    }

    /// [`Self::save`] with the weights stored at `precision`.
    pub fn save_as(&self, path: &Path, precision: Precision) -> Result<PathBuf, PolicyError> {
        write_atomically(path, &record_bytes(self, path, precision)?)?;
        Ok(path.to_path_buf())
    }

    /// Loads the record at `path` into a value head of `like`'s sizes (whose values it
    /// replaces), refusing a record of other sizes.
    pub fn load_like(like: Self, path: &Path, device: &B::Device) -> Result<Self, PolicyError> {
        let record = read_record(path, device)?;
        let expected = like.shapes();
        let loaded = like.load_record(record);
        let found = loaded.shapes();
        if found != expected {
            return Err(PolicyError::SizeMismatch {
                path: path.to_path_buf(),
                expected: format!("a value head of shapes {expected:?}"),
                found: format!("{found:?}"),
            });
        }
        Ok(loaded)
    }
}

#[cfg(test)]
mod tests;
