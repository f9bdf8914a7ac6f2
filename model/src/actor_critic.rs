//! The policy with a learned state value V(s) beside it, for actor-critic training (A2C and
//! PPO): the [`Value`] head reads either its own hidden layer, Linear(inputs -> hidden), ReLU,
//! or the policy's hidden units, and ends in Linear(hidden -> 1).
//!
//! As for the policy alone, training runs no Burn forward or backward per step: the weights are
//! copied out ([`ActorCriticSnapshot`]), whose forward pass touches only the first-layer rows
//! of the active inputs, and the gradient of PPO's loss (the clipped surrogate, the value loss
//! with optional clipping, the entropy bonus, CleanRL's `ppo_atari.py`) is backpropagation
//! written out ([`ActorCriticSnapshot::accumulate_ppo_gradient`]). Burn's autodiff through
//! [`ActorCritic::forward`] on dense inputs is the reference the tests hold it to.

use std::path::{Path, PathBuf};

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::activation::relu;
use burn::tensor::backend::AutodiffBackend;
use rand::SeedableRng;

use crate::backward::{PolicyGradient, MAX_ACTIONS};
use crate::forward::values;
use crate::record::{read_record, record_bytes, write_atomically};
use crate::reductions::{all_finite, sum_of_squares, sum_of_squares_of_rows};
use crate::split::split_off_front;
use crate::{
    linear_sparse, uniform_linear, ActiveInputs, Policy, PolicyConfig, PolicyError, PolicySnapshot,
};

/// `$body` with `$actions` bound to the number of actions `$count`, as a constant where it is
/// one of the action sets'.
macro_rules! with_actions {
    ($count:expr, |$actions:ident| $body:expr) => {
        match $count {
            2 => {
                let $actions = ConstActions::<2>;
                $body
            }
            3 => {
                let $actions = ConstActions::<3>;
                $body
            }
            6 => {
                let $actions = ConstActions::<6>;
                $body
            }
            count => {
                let $actions: usize = count;
                $body
            }
        }
    };
}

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
    pub fn snapshot(&self) -> ActorCriticSnapshot {
        ActorCriticSnapshot {
            policy: self.policy.snapshot(),
            value: self.value.snapshot(),
        }
    }
}

/// A linear layer of `weight` (`[inputs, outputs]`, row by row) and `bias`.
fn linear<B: Backend>(
    weight: &[f32],
    bias: &[f32],
    shape: [usize; 2],
    device: &B::Device,
) -> Linear<B> {
    let tensor = |values: &[f32], shape: Vec<usize>| TensorData::new(values.to_vec(), shape);
    Linear {
        weight: Param::from_tensor(Tensor::from_data(tensor(weight, shape.to_vec()), device)),
        bias: Some(Param::from_tensor(Tensor::from_data(
            tensor(bias, vec![shape[1]]),
            device,
        ))),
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
    pub fn snapshot(&self) -> ValueSnapshot {
        let (hidden_size, hidden_weight, hidden_bias) = match &self.hidden {
            Some(layer) => {
                let [_, h] = layer.weight.dims();
                (h, values(layer.weight.val()), bias_values(&layer.bias, h))
            }
            None => (0, Vec::new(), Vec::new()),
        };
        ValueSnapshot {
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
        write_atomically(path, &record_bytes(self, path)?)?;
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

/// A read-only copy of a [`Value`]'s parameters. `Send + Sync`.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueSnapshot {
    /// Units of its own hidden layer; 0 when it reads the policy's.
    hidden_size: usize,
    /// `[input_size, hidden_size]`, a row per input (empty when shared).
    hidden_weight: Vec<f32>,
    hidden_bias: Vec<f32>,
    /// One weight per hidden unit it reads.
    output_weight: Vec<f32>,
    /// One value.
    output_bias: Vec<f32>,
}

/// A read-only copy of an [`ActorCritic`]'s parameters on the CPU. `Send + Sync`.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorCriticSnapshot {
    pub policy: PolicySnapshot,
    pub value: ValueSnapshot,
}

/// What one forward pass of an [`ActorCriticSnapshot`] leaves behind; reused from step to step.
#[derive(Debug, Clone, Default)]
pub struct Activations {
    /// The policy's hidden units, after the ReLU.
    pub hidden: Vec<f32>,
    /// The value's own hidden units, after the ReLU (empty when it reads the policy's).
    pub value_hidden: Vec<f32>,
    /// log pi(. | s).
    pub log_probabilities: Vec<f32>,
    /// pi(. | s).
    pub probabilities: Vec<f32>,
}

/// The first layer of a sparse observation into `out`: the bias plus the weight rows of the
/// active inputs, then the ReLU (keeping NaN, so that a NaN weight reaches the loss check).
#[inline(always)]
fn first_layer(weight: &[f32], bias: &[f32], active: &[u32], out: &mut [f32]) {
    let h = bias.len();
    out.copy_from_slice(bias);
    for &i in active {
        let row = &weight[i as usize * h..(i as usize + 1) * h];
        for (acc, w) in out.iter_mut().zip(row) {
            *acc += w;
        }
    }
    relu_keeping_nan(out);
}

/// [`ActorCriticSnapshot::forward`], compiled for AVX2 too and chosen at run time (the same
/// bits): the rollouts' forward pass, a step of every emulator.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn forward(net: &ActorCriticSnapshot, active: &[u32], out: &mut Activations) -> f32 {
    net.forward_inline(active, out)
}

/// The ReLU, keeping NaN.
#[inline(always)]
fn relu_keeping_nan(out: &mut [f32]) {
    for x in out.iter_mut() {
        if !(*x > 0.0 || x.is_nan()) {
            *x = 0.0;
        }
    }
}

#[inline(always)]
fn log_softmax_in_place(logits: &mut [f32]) {
    let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let sum: f32 = logits.iter().map(|l| (l - max).exp()).sum();
    let log_sum = max + sum.ln();
    for l in logits.iter_mut() {
        *l -= log_sum;
    }
}

impl ActorCriticSnapshot {
    /// Every parameter as a slice: the policy's first layer's weight and bias, its output
    /// weight and bias, then the value head's in the same order (its own first layer's empty
    /// when it reads the policy's). [`ActorCriticGradient::parts`] lays its values out alike.
    pub(crate) fn parts_mut(&mut self) -> [&mut [f32]; 8] {
        let p = &mut self.policy;
        let v = &mut self.value;
        [
            &mut p.hidden_weight,
            &mut p.hidden_bias,
            &mut p.output_weight,
            &mut p.output_bias,
            &mut v.hidden_weight,
            &mut v.hidden_bias,
            &mut v.output_weight,
            &mut v.output_bias,
        ]
    }

    /// The values per row of the policy's first-layer weight and of the value's own (0 when
    /// it reads the policy's), parts 0 and 4 of [`ActorCriticSnapshot::parts_mut`].
    pub(crate) fn first_layer_widths(&self) -> [usize; 2] {
        [self.policy.hidden_size, self.value.hidden_size]
    }

    /// The first layers' rows: one per input.
    pub(crate) fn first_layer_rows(&self) -> usize {
        self.policy.hidden_weight.len() / self.policy.hidden_size.max(1)
    }

    /// The lengths of [`ActorCriticSnapshot::parts_mut`], to check saved state against.
    pub(crate) fn shapes(&self) -> Vec<usize> {
        let (p, v) = (&self.policy, &self.value);
        [
            &p.hidden_weight,
            &p.hidden_bias,
            &p.output_weight,
            &p.output_bias,
            &v.hidden_weight,
            &v.hidden_bias,
            &v.output_weight,
            &v.output_bias,
        ]
        .iter()
        .map(|part| part.len())
        .collect()
    }

    /// A Burn module holding these weights, for saving and evaluation.
    pub fn to_module<B: Backend>(&self, device: &B::Device) -> ActorCritic<B> {
        let p = &self.policy;
        let v = &self.value;
        let inputs = p.hidden_weight.len() / p.hidden_size.max(1);
        let policy = Policy {
            hidden: linear(
                &p.hidden_weight,
                &p.hidden_bias,
                [inputs, p.hidden_size],
                device,
            ),
            output: linear(
                &p.output_weight,
                &p.output_bias,
                [p.hidden_size, p.num_actions],
                device,
            ),
        };
        let hidden = (v.hidden_size > 0).then(|| {
            linear(
                &v.hidden_weight,
                &v.hidden_bias,
                [inputs, v.hidden_size],
                device,
            )
        });
        let reads = v.output_weight.len();
        ActorCritic {
            policy,
            value: Value {
                hidden,
                output: linear(&v.output_weight, &v.output_bias, [reads, 1], device),
            },
        }
    }

    /// Whether every parameter is a finite number.
    pub fn is_finite(&self) -> bool {
        let v = &self.value;
        self.policy.is_finite()
            && [
                &v.hidden_weight,
                &v.hidden_bias,
                &v.output_weight,
                &v.output_bias,
            ]
            .iter()
            .all(|p| all_finite(p))
    }

    /// The forward pass of one observation given by its active inputs: pi(. | s) and its
    /// logarithm into `out`, with the hidden activations; returns V(s).
    pub fn forward(&self, active: &[u32], out: &mut Activations) -> f32 {
        forward(self, active, out)
    }

    #[inline(always)]
    fn forward_inline(&self, active: &[u32], out: &mut Activations) -> f32 {
        let (p, v) = (&self.policy, &self.value);
        out.hidden.resize(p.hidden_size, 0.0);
        first_layer(&p.hidden_weight, &p.hidden_bias, active, &mut out.hidden);
        if v.hidden_size > 0 {
            out.value_hidden.resize(v.hidden_size, 0.0);
            first_layer(
                &v.hidden_weight,
                &v.hidden_bias,
                active,
                &mut out.value_hidden,
            );
        }
        self.heads(out)
    }

    /// The forward pass on from the hidden units in `out` (after the ReLU): pi(. | s) and its
    /// logarithm into `out`; returns V(s).
    #[inline(always)]
    fn heads(&self, out: &mut Activations) -> f32 {
        with_actions!(self.policy.num_actions, |actions| {
            self.heads_for(out, actions)
        })
    }

    #[inline(always)]
    fn heads_for(&self, out: &mut Activations, actions: impl Actions) -> f32 {
        let p = &self.policy;
        let a = actions.count();
        let mut logits = [0.0f32; MAX_ACTIONS];
        let logits = &mut logits[..a];
        logits.copy_from_slice(&p.output_bias);
        // Every unit is added, an inactive one as 0 x w, which changes no sum, without a
        // branch the CPU cannot predict.
        for (&x, row) in out.hidden.iter().zip(p.output_weight.chunks_exact(a)) {
            for k in 0..a {
                logits[k] += x * row[k];
            }
        }
        log_softmax_in_place(logits);
        out.log_probabilities.clear();
        out.log_probabilities.extend_from_slice(logits);
        out.probabilities.clear();
        out.probabilities.extend(logits.iter().map(|l| l.exp()));
        let v = &self.value;
        let reads: &[f32] = if v.hidden_size > 0 {
            &out.value_hidden
        } else {
            &out.hidden
        };
        v.output_bias[0]
            + reads
                .iter()
                .zip(&v.output_weight)
                .map(|(x, w)| x * w)
                .sum::<f32>()
    }

    /// Adds to `gradient` the gradient of `weight` times the PPO loss of one sample under the
    /// current parameters (a minibatch's mean: `weight` = 1 / its size), and returns the
    /// sample's loss terms times `weight`:
    ///
    /// - the surrogate: max(-A ratio, -A clip(ratio, 1 - eps, 1 + eps)), ratio = pi(a|s) /
    ///   pi_old(a|s); without clipping (A2C) -A ratio;
    /// - the value loss: 0.5 max((V - R)^2, (V_old + clip(V - V_old, -c, c) - R)^2), or 0.5
    ///   (V - R)^2 without clipping;
    /// - the entropy H = -sum_k pi_k log pi_k, subtracted with its coefficient.
    ///
    /// Each term's gradient at the logits or the value, backpropagated through the layers
    /// written out: d/dlog pi(a) of the surrogate is -A ratio unless the clipped term is the
    /// larger (then 0), and d log pi(a) / dz_k = onehot_k - pi_k; dH/dz_k = -pi_k (log pi_k +
    /// H); d/dV of the value loss is V - R unless the clipped term is the larger (then 0).
    pub fn accumulate_ppo_gradient(
        &self,
        gradient: &mut ActorCriticGradient,
        sample: &PpoSample,
        loss: &PpoLoss,
        weight: f32,
    ) -> PpoTerms {
        let mut activations = std::mem::take(&mut gradient.activations);
        let mut d_hidden = std::mem::take(&mut gradient.d_hidden);
        let mut d_value_hidden = std::mem::take(&mut gradient.d_value_hidden);
        let at_output = self.sample_derivatives(sample, loss, weight, &mut activations);
        d_hidden.resize(self.policy.hidden_size, 0.0);
        d_value_hidden.resize(self.value.hidden_size, 0.0);
        self.hidden_derivatives(&activations, &at_output, &mut d_hidden, &mut d_value_hidden);
        let hidden = Hidden {
            policy: &activations.hidden,
            value: &activations.value_hidden,
            d_policy: &d_hidden,
            d_value: &d_value_hidden,
        };
        self.add_output_layers(gradient, &hidden, &at_output);
        gradient.touched.add(sample.active);
        add_rows(&mut gradient.policy.hidden_weight, sample.active, &d_hidden);
        add_rows(
            &mut gradient.value.hidden_weight,
            sample.active,
            &d_value_hidden,
        );
        gradient.activations = activations;
        gradient.d_hidden = d_hidden;
        gradient.d_value_hidden = d_value_hidden;
        at_output.terms
    }

    /// The forward pass of `sample` into `activations`, and the derivatives of `weight` times
    /// its loss at the logits and at V, with its loss terms times `weight`.
    fn sample_derivatives(
        &self,
        sample: &PpoSample,
        loss: &PpoLoss,
        weight: f32,
        activations: &mut Activations,
    ) -> AtOutput {
        let value = self.forward(sample.active, activations);
        self.derivatives(value, sample, loss, weight, activations)
    }

    /// [`Self::sample_derivatives`] after the forward pass: `activations` holds it, `value`
    /// is V(s).
    #[inline(always)]
    fn derivatives(
        &self,
        value: f32,
        sample: &PpoSample,
        loss: &PpoLoss,
        weight: f32,
        activations: &Activations,
    ) -> AtOutput {
        let log_p = &activations.log_probabilities;
        let p = &activations.probabilities;

        // The surrogate and its derivative with respect to log pi(a | s).
        let log_ratio = log_p[sample.action] - sample.old_log_probability;
        let ratio = log_ratio.exp();
        let advantage = sample.advantage;
        let unclipped = -advantage * ratio;
        let (policy_loss, d_log_p, clipped) = match loss.clip {
            Some(eps) => {
                let clipped = -advantage * ratio.clamp(1.0 - eps, 1.0 + eps);
                let outside = if (ratio - 1.0).abs() > eps { 1.0 } else { 0.0 };
                if unclipped >= clipped {
                    (unclipped, -advantage * ratio, outside)
                } else {
                    (clipped, 0.0, outside)
                }
            }
            None => (unclipped, -advantage * ratio, 0.0),
        };

        // The entropy.
        let entropy: f32 = -p.iter().zip(log_p).map(|(p, l)| p * l).sum::<f32>();

        // The value loss and its derivative with respect to V(s).
        let error = value - sample.target;
        let squared = error * error;
        let (value_loss, d_value) = match loss.value_clip {
            Some(c) => {
                let clipped_value = sample.old_value + (value - sample.old_value).clamp(-c, c);
                let clipped_error = clipped_value - sample.target;
                let clipped_squared = clipped_error * clipped_error;
                if squared >= clipped_squared {
                    (0.5 * squared, error)
                } else {
                    (0.5 * clipped_squared, 0.0)
                }
            }
            None => (0.5 * squared, error),
        };

        // d(weight * loss) at the logits and at V.
        let a = self.policy.num_actions;
        let mut d_logits = [0.0f32; MAX_ACTIONS];
        for (k, d) in d_logits[..a].iter_mut().enumerate() {
            let onehot = if k == sample.action { 1.0 } else { 0.0 };
            *d = weight
                * (d_log_p * (onehot - p[k])
                    + loss.entropy_coefficient * p[k] * (log_p[k] + entropy));
        }
        let d_value = weight * loss.value_coefficient * d_value;

        let total =
            policy_loss - loss.entropy_coefficient * entropy + loss.value_coefficient * value_loss;
        AtOutput {
            d_logits,
            d_value,
            terms: PpoTerms {
                policy_loss: weight * policy_loss,
                value_loss: weight * value_loss,
                entropy: weight * entropy,
                approx_kl: weight * ((ratio - 1.0) - log_ratio),
                clipped: weight * clipped,
                loss: weight * total,
            },
        }
    }

    /// Backpropagation from the logits and V to the pre-activations of the hidden layers: the
    /// policy's into `d_hidden` (taking the value's share when it is shared), the value's own
    /// into `d_value_hidden` (empty when shared).
    #[inline(always)]
    fn hidden_derivatives(
        &self,
        activations: &Activations,
        at_output: &AtOutput,
        d_hidden: &mut [f32],
        d_value_hidden: &mut [f32],
    ) {
        with_actions!(self.policy.num_actions, |actions| {
            self.hidden_derivatives_for(activations, at_output, d_hidden, d_value_hidden, actions)
        })
    }

    #[inline(always)]
    fn hidden_derivatives_for(
        &self,
        activations: &Activations,
        at_output: &AtOutput,
        d_hidden: &mut [f32],
        d_value_hidden: &mut [f32],
        actions: impl Actions,
    ) {
        let p = &self.policy;
        let v = &self.value;
        let a = actions.count();
        let shared = v.hidden_size == 0;
        let d_logits = &at_output.d_logits[..a];
        // Computed for every unit and then kept or not, without a branch: whether a unit is
        // active is a coin flip the CPU cannot predict.
        let d_value = if shared { at_output.d_value } else { 0.0 };
        let value_weights = v.output_weight.iter().chain(std::iter::repeat(&0.0));
        let units = d_hidden.iter_mut().zip(&activations.hidden);
        let rows = p.output_weight.chunks_exact(a).zip(value_weights);
        for ((d, &x), (w_row, &w_value)) in units.zip(rows) {
            let mut back = 0.0;
            for k in 0..a {
                back += w_row[k] * d_logits[k];
            }
            if shared {
                back += w_value * d_value;
            }
            *d = if x > 0.0 { back } else { 0.0 };
        }
        for (j, d) in d_value_hidden.iter_mut().enumerate() {
            *d = if activations.value_hidden[j] > 0.0 {
                v.output_weight[j] * at_output.d_value
            } else {
                0.0
            };
        }
    }

    /// Adds one sample's gradient of every parameter but the first layers' weights: the output
    /// layers' weights and biases, and the first layers' biases.
    #[inline(always)]
    fn add_output_layers(
        &self,
        gradient: &mut ActorCriticGradient,
        hidden: &Hidden,
        at_output: &AtOutput,
    ) {
        let mut shares = gradient.output_shares(1);
        self.add_output_share(&mut shares[0], hidden, at_output);
    }

    /// [`Self::add_output_layers`] for the hidden units of `share`.
    #[inline(always)]
    fn add_output_share(&self, share: &mut OutputShare, hidden: &Hidden, at_output: &AtOutput) {
        with_actions!(self.policy.num_actions, |actions| {
            self.add_output_share_for(share, hidden, at_output, actions)
        })
    }

    #[inline(always)]
    fn add_output_share_for(
        &self,
        share: &mut OutputShare,
        hidden: &Hidden,
        at_output: &AtOutput,
        actions: impl Actions,
    ) {
        let a = actions.count();
        let shared = self.value.hidden_size == 0;
        let d_logits = &at_output.d_logits[..a];
        if let Some((output_bias, value_output_bias)) = share.biases.as_mut() {
            for (b, d) in output_bias.iter_mut().zip(d_logits) {
                *b += d;
            }
            **value_output_bias += at_output.d_value;
        }
        let (units, value_units) = (share.units.clone(), share.value_units.clone());
        // An inactive unit adds x d = 0, which leaves every sum as it is (a sum of gradients
        // is never -0), without a branch the CPU cannot predict.
        let x = &hidden.policy[units.clone()];
        for (g_row, &x) in share.output_weight.chunks_exact_mut(a).zip(x) {
            let x = if x > 0.0 { x } else { 0.0 };
            for k in 0..a {
                g_row[k] += x * d_logits[k];
            }
        }
        let d_policy = &hidden.d_policy[units.clone()];
        for (b, d) in share.hidden_bias.iter_mut().zip(d_policy) {
            *b += d;
        }
        let reads = if shared {
            &hidden.policy[units]
        } else {
            &hidden.value[value_units.clone()]
        };
        for (g, x) in share.value_output_weight.iter_mut().zip(reads) {
            *g += x * at_output.d_value;
        }
        let d_value = &hidden.d_value[value_units];
        for (b, d) in share.value_hidden_bias.iter_mut().zip(d_value) {
            *b += d;
        }
    }
}

/// The number of actions, a constant where it is one of the action sets' (2, 3 or 6) so that
/// the loops over the actions unroll and the loops around them vectorise.
trait Actions: Copy {
    fn count(self) -> usize;
}

impl Actions for usize {
    #[inline(always)]
    fn count(self) -> usize {
        self
    }
}

#[derive(Debug, Clone, Copy)]
struct ConstActions<const A: usize>;

impl<const A: usize> Actions for ConstActions<A> {
    #[inline(always)]
    fn count(self) -> usize {
        A
    }
}

/// The part of a gradient that [`ActorCriticSnapshot::add_output_layers`] writes for the
/// policy's hidden units `units` and the value's own `value_units`: one thread's share of a
/// minibatch's. One share holds the output biases.
struct OutputShare<'a> {
    units: std::ops::Range<usize>,
    value_units: std::ops::Range<usize>,
    /// The policy's output weights of `units` (a row of one per action each) and their
    /// first-layer biases.
    output_weight: &'a mut [f32],
    hidden_bias: &'a mut [f32],
    /// The value's output weights of the units it reads among `units` (shared) or
    /// `value_units` (its own), and its first-layer biases of `value_units` (none when shared).
    value_output_weight: &'a mut [f32],
    value_hidden_bias: &'a mut [f32],
    /// The policy's output biases and the value's.
    biases: Option<(&'a mut [f32], &'a mut f32)>,
}

/// One sample's derivatives of its weighted loss at the logits and at V, and its terms.
#[derive(Debug, Clone, Copy, Default)]
struct AtOutput {
    d_logits: [f32; MAX_ACTIONS],
    d_value: f32,
    terms: PpoTerms,
}

/// One sample's hidden activations (after the ReLU) and the derivatives at their
/// pre-activations; the value's are empty when it reads the policy's.
struct Hidden<'a> {
    policy: &'a [f32],
    value: &'a [f32],
    d_policy: &'a [f32],
    d_value: &'a [f32],
}

/// Adds `d_hidden` to the first-layer weight rows of the `active` inputs (rows of
/// `d_hidden.len()` values; none for a value head that reads the policy's layer).
fn add_rows(weight: &mut [f32], active: &[u32], d_hidden: &[f32]) {
    let h = d_hidden.len();
    if h == 0 {
        return;
    }
    for &i in active {
        let row = &mut weight[i as usize * h..(i as usize + 1) * h];
        for (g, d) in row.iter_mut().zip(d_hidden) {
            *g += d;
        }
    }
}

/// The settings of PPO's loss, L = L_surrogate - c_entropy H + c_value L_value, each a mean
/// over the minibatch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PpoLoss {
    /// epsilon of the clipped surrogate; none: the plain surrogate -A ratio (A2C).
    pub clip: Option<f32>,
    /// The most V may move from its rollout value in the value loss; none: no clipping.
    pub value_clip: Option<f32>,
    pub value_coefficient: f32,
    pub entropy_coefficient: f32,
}

/// One step of a rollout, as the loss sees it.
#[derive(Debug, Clone, Copy)]
pub struct PpoSample<'a> {
    /// s, as its active inputs.
    pub active: &'a [u32],
    /// a, an index into the action set.
    pub action: usize,
    /// log pi_old(a | s), from the rollout.
    pub old_log_probability: f32,
    /// V_old(s), from the rollout.
    pub old_value: f32,
    /// The advantage (normalised with its minibatch, or not).
    pub advantage: f32,
    /// The value target R = A + V_old (with the advantage before normalisation).
    pub target: f32,
}

/// The loss terms of a sample times its weight, or their sums over a minibatch (its means).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PpoTerms {
    /// The surrogate's loss (clipped or not).
    pub policy_loss: f32,
    /// The value loss, 0.5 (V - R)^2 (clipped or not).
    pub value_loss: f32,
    /// The policy's entropy H.
    pub entropy: f32,
    /// (ratio - 1) - log ratio, an estimate of KL(pi_old || pi).
    pub approx_kl: f32,
    /// 1 where |ratio - 1| > epsilon.
    pub clipped: f32,
    /// The total: policy_loss - c_entropy entropy + c_value value_loss.
    pub loss: f32,
}

impl std::ops::AddAssign for PpoTerms {
    fn add_assign(&mut self, other: Self) {
        self.policy_loss += other.policy_loss;
        self.value_loss += other.value_loss;
        self.entropy += other.entropy;
        self.approx_kl += other.approx_kl;
        self.clipped += other.clipped;
        self.loss += other.loss;
    }
}

/// A gradient of a value head's parameters, laid out as in [`ValueSnapshot`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ValueGradient {
    hidden_weight: Vec<f32>,
    hidden_bias: Vec<f32>,
    output_weight: Vec<f32>,
    output_bias: Vec<f32>,
}

/// A gradient of an [`ActorCritic`]'s parameters, with the buffers the written-out
/// backpropagation reuses.
#[derive(Debug, Clone, Default)]
pub struct ActorCriticGradient {
    pub(crate) policy: PolicyGradient,
    pub(crate) value: ValueGradient,
    /// The first-layer rows written since the last clear.
    touched: TouchedRows,
    activations: Activations,
    d_hidden: Vec<f32>,
    d_value_hidden: Vec<f32>,
    minibatch: minibatch::MinibatchScratch,
}

/// The first-layer rows a gradient has been added to since it was last cleared: an update
/// touches a few thousand of the 19,200 rows, and clearing the gradient and taking its norm
/// need pass over no others (those are 0).
#[derive(Debug, Clone, Default)]
struct TouchedRows {
    /// Every row added to, once each.
    rows: Vec<u32>,
    /// Bit i of word i / 64 set: row i is in `rows`.
    seen: Vec<u64>,
    /// Rows were written without being listed (Burn's autodiff gradient): any may be non-zero.
    everything: bool,
}

impl TouchedRows {
    fn add(&mut self, active: &[u32]) {
        for &i in active {
            let (word, bit) = (i as usize / 64, 1u64 << (i % 64));
            if word >= self.seen.len() {
                self.seen.resize(word + 1, 0);
            }
            if self.seen[word] & bit == 0 {
                self.seen[word] |= bit;
                self.rows.push(i);
            }
        }
    }

    fn reset(&mut self) {
        for &i in &self.rows {
            self.seen[i as usize / 64] = 0;
        }
        self.rows.clear();
        self.everything = false;
    }
}

impl ActorCriticGradient {
    /// A zero gradient for a network of `snapshot`'s sizes.
    pub fn zeros_like(snapshot: &ActorCriticSnapshot) -> Self {
        let v = &snapshot.value;
        Self {
            policy: PolicyGradient::zeros_like(&snapshot.policy),
            value: ValueGradient {
                hidden_weight: vec![0.0; v.hidden_weight.len()],
                hidden_bias: vec![0.0; v.hidden_bias.len()],
                output_weight: vec![0.0; v.output_weight.len()],
                output_bias: vec![0.0; v.output_bias.len()],
            },
            ..Self::default()
        }
    }

    fn value_parts_mut(&mut self) -> [&mut [f32]; 4] {
        let v = &mut self.value;
        [
            &mut v.hidden_weight,
            &mut v.hidden_bias,
            &mut v.output_weight,
            &mut v.output_bias,
        ]
    }

    fn value_parts(&self) -> [&[f32]; 4] {
        let v = &self.value;
        [
            &v.hidden_weight,
            &v.hidden_bias,
            &v.output_weight,
            &v.output_bias,
        ]
    }

    /// Every value, laid out as [`ActorCriticSnapshot::parts_mut`].
    pub(crate) fn parts(&self) -> [&[f32]; 8] {
        let [a, b, c, d] = self.policy.parts();
        let [e, f, g, h] = self.value_parts();
        [a, b, c, d, e, f, g, h]
    }

    /// Every value: the policy's (as [`PolicyGradient::values`]), then the value head's
    /// (its own first layer's weight and bias, if any, then its output weight and bias).
    pub fn values(&self) -> impl Iterator<Item = f32> + '_ {
        self.policy
            .values()
            .chain(self.value_parts().into_iter().flatten().copied())
    }

    /// Sets every value to zero, keeping the buffers: of the first layers, only the rows
    /// written since the last clear.
    pub fn clear(&mut self) {
        if self.touched.everything {
            self.policy.clear();
            for part in self.value_parts_mut() {
                part.fill(0.0);
            }
        } else {
            let widths = self.first_layer_widths();
            let rows = &self.touched.rows;
            let [hw, hb, ow, ob] = self.policy.parts_mut();
            let v = &mut self.value;
            for (weight, width) in [(hw, widths[0]), (&mut v.hidden_weight[..], widths[1])] {
                for &i in rows {
                    weight[i as usize * width..(i as usize + 1) * width].fill(0.0);
                }
            }
            for part in [
                hb,
                ow,
                ob,
                &mut v.hidden_bias,
                &mut v.output_weight,
                &mut v.output_bias,
            ] {
                part.fill(0.0);
            }
        }
        self.touched.reset();
    }

    /// The L2 norm over every parameter of both heads (NaN or infinite if any value is). Of
    /// the first layers only the rows written since the last clear are read; the sum is the
    /// same to the bit as over every value ([`sum_of_squares_of_rows`]).
    pub fn norm(&self) -> f64 {
        let widths = self.first_layer_widths();
        let of = |part: &[f32], width: Option<usize>| match width {
            Some(width) if !self.touched.everything => {
                sum_of_squares_of_rows(part, width, &self.touched.rows)
            }
            _ => sum_of_squares(part),
        };
        let [hw, hb, ow, ob] = self.policy.parts();
        let [vw, vb, vow, vob] = self.value_parts();
        [
            of(hw, Some(widths[0])),
            of(hb, None),
            of(ow, None),
            of(ob, None),
            of(vw, Some(widths[1])),
            of(vb, None),
            of(vow, None),
            of(vob, None),
        ]
        .into_iter()
        .sum::<f64>()
        .sqrt()
    }

    /// The first-layer rows written since the last clear, once each, in no order; `None`
    /// where any row may be non-zero.
    pub(crate) fn touched_rows(&self) -> Option<&[u32]> {
        (!self.touched.everything).then_some(&self.touched.rows[..])
    }

    /// The values per row of the policy's first-layer weight and of the value's own (0 when
    /// it reads the policy's).
    fn first_layer_widths(&self) -> [usize; 2] {
        [self.policy.hidden_bias.len(), self.value.hidden_bias.len()]
    }

    /// The output layers' and first-layer biases' gradient in `count` shares (at most), each
    /// a range of hidden units, the first with the output biases.
    fn output_shares(&mut self, count: usize) -> Vec<OutputShare<'_>> {
        let [h, vh] = self.first_layer_widths();
        let a = self.policy.output_bias.len();
        let shared = vh == 0;
        let count = count.clamp(1, h.max(1));
        let [_, hidden_bias, output_weight, output_bias] = self.policy.parts_mut();
        let v = &mut self.value;
        let (mut output_weight, mut hidden_bias) = (output_weight, hidden_bias);
        let mut value_output_weight = &mut v.output_weight[..];
        let mut value_hidden_bias = &mut v.hidden_bias[..];
        let mut biases = Some((output_bias, &mut v.output_bias[0]));
        let bounds = |n: usize, k: usize| n * k / count;
        (0..count)
            .map(|k| {
                let units = bounds(h, k)..bounds(h, k + 1);
                let value_units = bounds(vh, k)..bounds(vh, k + 1);
                let value_reads = if shared {
                    units.len()
                } else {
                    value_units.len()
                };
                OutputShare {
                    output_weight: split_off_front(&mut output_weight, units.len() * a),
                    hidden_bias: split_off_front(&mut hidden_bias, units.len()),
                    value_output_weight: split_off_front(&mut value_output_weight, value_reads),
                    value_hidden_bias: split_off_front(&mut value_hidden_bias, value_units.len()),
                    biases: biases.take(),
                    units,
                    value_units,
                }
            })
            .collect()
    }

    /// Multiplies every value by `factor`.
    pub fn scale(&mut self, factor: f32) {
        // An infinite or NaN factor makes the zeros NaN: every row is then written.
        self.touched.everything |= !factor.is_finite();
        self.policy.scale(factor);
        for part in self.value_parts_mut() {
            for x in part.iter_mut() {
                *x *= factor;
            }
        }
    }

    /// Adds the gradients of `model`'s parameters from a backward pass through it (`grads`):
    /// the autodiff path's way into the same clipping and optimizer step as the written-out
    /// gradient. `model` has this gradient's sizes (it is made from the same weights).
    pub fn add_autodiff<B: AutodiffBackend>(
        &mut self,
        model: &ActorCritic<B>,
        grads: &B::Gradients,
    ) {
        self.touched.everything = true;
        let mut layers = vec![&model.policy.hidden, &model.policy.output];
        layers.extend(&model.value.hidden);
        layers.push(&model.value.output);
        let [hw, hb, ow, ob] = self.policy.parts_mut();
        let v = &mut self.value;
        let mut parts = vec![(hw, hb), (ow, ob)];
        if model.value.hidden.is_some() {
            parts.push((&mut v.hidden_weight[..], &mut v.hidden_bias[..]));
        }
        parts.push((&mut v.output_weight[..], &mut v.output_bias[..]));
        for (layer, (weight, bias)) in layers.into_iter().zip(parts) {
            if let Some(g) = layer.weight.grad(grads) {
                add_values(weight, g);
            }
            if let Some(g) = layer.bias.as_ref().and_then(|b| b.grad(grads)) {
                add_values(bias, g);
            }
        }
    }

    /// The gradient as Burn's optimizers take it, keyed by `model`'s parameter ids.
    pub fn to_params<B: AutodiffBackend>(&self, model: &ActorCritic<B>) -> GradientsParams {
        let mut params = GradientsParams::new();
        self.policy.register_into(&model.policy, &mut params);
        let device = model.value.output.weight.device();
        let tensor2 = |v: &[f32], shape: [usize; 2]| {
            Tensor::<B::InnerBackend, 2>::from_data(TensorData::new(v.to_vec(), shape), &device)
        };
        let tensor1 = |v: &[f32]| {
            Tensor::<B::InnerBackend, 1>::from_data(TensorData::new(v.to_vec(), [v.len()]), &device)
        };
        let v = &self.value;
        if let Some(layer) = &model.value.hidden {
            params.register(
                layer.weight.id,
                tensor2(&v.hidden_weight, layer.weight.dims()),
            );
            if let Some(b) = &layer.bias {
                params.register(b.id, tensor1(&v.hidden_bias));
            }
        }
        let output = &model.value.output;
        params.register(
            output.weight.id,
            tensor2(&v.output_weight, output.weight.dims()),
        );
        if let Some(b) = &output.bias {
            params.register(b.id, tensor1(&v.output_bias));
        }
        params
    }
}

/// Adds a tensor's values, row-major, to `out`.
fn add_values<B: Backend, const D: usize>(out: &mut [f32], tensor: Tensor<B, D>) {
    let data = tensor.into_data().convert::<f32>();
    let values = data.as_slice::<f32>().expect("converted to f32");
    assert_eq!(
        out.len(),
        values.len(),
        "a gradient of another network's sizes"
    );
    for (o, v) in out.iter_mut().zip(values) {
        *o += v;
    }
}

mod minibatch;
#[cfg(test)]
mod tests;
