//! [`ActorCriticWeights`], an [`ActorCritic`]'s weights copied out for sampling, and its
//! forward pass: only the first-layer rows of the active inputs are read, and the
//! [`Activations`] it leaves are what the written-out gradient (`backward.rs`) starts from.

use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;

use super::{ActorCritic, Value};
use crate::backward::MAX_ACTIONS;
use crate::reductions::all_finite;
use crate::{Policy, PolicyWeights};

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
pub(super) use with_actions;

/// A read-only copy of a [`Value`]'s parameters. `Send + Sync`.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueWeights {
    /// Units of its own hidden layer; 0 when it reads the policy's.
    pub(super) hidden_size: usize,
    /// `[input_size, hidden_size]`, a row per input (empty when shared).
    pub(super) hidden_weight: Vec<f32>,
    pub(super) hidden_bias: Vec<f32>,
    /// One weight per hidden unit it reads.
    pub(super) output_weight: Vec<f32>,
    /// One value.
    pub(super) output_bias: Vec<f32>,
}

/// A read-only copy of an [`ActorCritic`]'s parameters on the CPU. `Send + Sync`.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorCriticWeights {
    pub policy: PolicyWeights,
    pub value: ValueWeights,
}

/// What one forward pass of an [`ActorCriticWeights`] leaves behind; reused from step to step.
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

/// [`ActorCriticWeights::forward`], compiled for AVX2 too and chosen at run time (the same
/// bits): the rollouts' forward pass, a step of every emulator.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn forward(net: &ActorCriticWeights, active: &[u32], out: &mut Activations) -> f32 {
    net.forward_inline(active, out)
}

/// The ReLU, keeping NaN.
#[inline(always)]
pub(super) fn relu_keeping_nan(out: &mut [f32]) {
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

impl ActorCriticWeights {
    /// Every parameter as a slice: the policy's first layer's weight and bias, its output
    /// weight and bias, then the value head's in the same order (its own first layer's empty
    /// when it reads the policy's). [`ActorCriticGradient::parts`] lays its values out alike.
    ///
    /// [`ActorCriticGradient::parts`]: super::ActorCriticGradient::parts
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
    /// it reads the policy's), parts 0 and 4 of [`ActorCriticWeights::parts_mut`].
    pub(crate) fn first_layer_widths(&self) -> [usize; 2] {
        [self.policy.hidden_size, self.value.hidden_size]
    }

    /// The first layers' rows: one per input.
    pub(crate) fn first_layer_rows(&self) -> usize {
        self.policy.hidden_weight.len() / self.policy.hidden_size.max(1)
    }

    /// The lengths of [`ActorCriticWeights::parts_mut`], to check saved state against.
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
    pub(super) fn heads(&self, out: &mut Activations) -> f32 {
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

/// The number of actions, a constant where it is one of the action sets' (2, 3 or 6) so that
/// the loops over the actions unroll and the loops around them vectorise.
pub(super) trait Actions: Copy {
    fn count(self) -> usize;
}

impl Actions for usize {
    #[inline(always)]
    fn count(self) -> usize {
        self
    }
}

#[derive(Debug, Clone, Copy)]
pub(super) struct ConstActions<const A: usize>;

impl<const A: usize> Actions for ConstActions<A> {
    #[inline(always)]
    fn count(self) -> usize {
        A
    }
}
