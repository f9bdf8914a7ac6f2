//! The policy's weights copied out of Burn, for choosing actions one step at a time.
//!
//! Sampling an action needs no autodiff graph and touches only the ~40 weight rows of the
//! active inputs; doing it in plain Rust avoids creating tensors on every emulator step
//! (and, on an accelerator backend, a device round trip per step). [`Policy::snapshot`]
//! copies the weights once per update; the tests check it against the Burn forward.

use burn::prelude::*;

use crate::Policy;

/// A read-only copy of a [`Policy`]'s parameters on the CPU. `Send + Sync`.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicySnapshot {
    hidden_size: usize,
    num_actions: usize,
    /// `[input_size, hidden_size]`, a row per input.
    hidden_weight: Vec<f32>,
    hidden_bias: Vec<f32>,
    /// `[hidden_size, num_actions]`.
    output_weight: Vec<f32>,
    output_bias: Vec<f32>,
}

fn values<B: Backend, const D: usize>(tensor: Tensor<B, D>) -> Vec<f32> {
    tensor
        .into_data()
        .convert::<f32>()
        .to_vec()
        .expect("converted to f32")
}

impl<B: Backend> Policy<B> {
    /// Copies the parameters out for per-step action selection.
    pub fn snapshot(&self) -> PolicySnapshot {
        let config = self.config();
        let bias = |b: &Option<burn::module::Param<Tensor<B, 1>>>, n| match b {
            Some(b) => values(b.val()),
            None => vec![0.0; n],
        };
        PolicySnapshot {
            hidden_size: config.hidden_size,
            num_actions: config.num_actions,
            hidden_weight: values(self.hidden.weight.val()),
            hidden_bias: bias(&self.hidden.bias, config.hidden_size),
            output_weight: values(self.output.weight.val()),
            output_bias: bias(&self.output.bias, config.num_actions),
        }
    }
}

/// Reusable buffers for [`PolicySnapshot::probabilities_into`].
#[derive(Debug, Default, Clone)]
pub struct Scratch {
    hidden: Vec<f32>,
}

impl PolicySnapshot {
    pub fn num_actions(&self) -> usize {
        self.num_actions
    }

    /// Action probabilities of one observation given by its active inputs.
    pub fn probabilities(&self, active: &[u32]) -> Vec<f32> {
        let mut out = vec![0.0; self.num_actions];
        self.probabilities_into(active, &mut Scratch::default(), &mut out);
        out
    }

    /// Action probabilities into `out` (`num_actions` long), allocating nothing once `scratch`
    /// has grown.
    pub fn probabilities_into(&self, active: &[u32], scratch: &mut Scratch, out: &mut [f32]) {
        let h = self.hidden_size;
        let hidden = &mut scratch.hidden;
        hidden.clear();
        hidden.extend_from_slice(&self.hidden_bias);
        for &i in active {
            let row = &self.hidden_weight[i as usize * h..(i as usize + 1) * h];
            for (acc, w) in hidden.iter_mut().zip(row) {
                *acc += w;
            }
        }
        out.copy_from_slice(&self.output_bias);
        for (j, &x) in hidden.iter().enumerate() {
            if x > 0.0 {
                let row = &self.output_weight[j * self.num_actions..(j + 1) * self.num_actions];
                for (logit, w) in out.iter_mut().zip(row) {
                    *logit += x * w;
                }
            }
        }
        softmax_in_place(out);
    }
}

fn softmax_in_place(logits: &mut [f32]) {
    let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for l in logits.iter_mut() {
        *l = (*l - max).exp();
        sum += *l;
    }
    for l in logits.iter_mut() {
        *l /= sum;
    }
}
