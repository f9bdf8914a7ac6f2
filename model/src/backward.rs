//! The gradient of the policy-gradient loss, by backpropagation through the two layers written
//! out: what training uses. Per step it touches only the first-layer rows of the active inputs
//! and uses the activations kept from sampling, so an update costs about as much as the
//! forward passes did. Burn's autodiff through [`crate::Policy`] is the reference the tests
//! hold it to.

use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;

use crate::reductions::sum_of_squares;
use crate::{Policy, PolicyWeights};

impl PolicyWeights {
    /// Adds to `gradient` the gradient of `weight * -log pi(action | s)` for one step, from the
    /// step's `hidden` activations and `probabilities` as [`Self::forward_into`] gave them.
    /// Returns the step's loss term. This is backpropagation through the two layers written
    /// out: d/dz = weight * (p - onehot(action)) at the logits, then through the output layer,
    /// the ReLU and the first layer, whose rows are touched only for the active inputs.
    pub fn accumulate_gradient(
        &self,
        gradient: &mut PolicyGradient,
        active: &[u32],
        hidden: &[f32],
        probabilities: &[f32],
        action: usize,
        weight: f32,
    ) -> f32 {
        let (h, a) = (self.hidden_size, self.num_actions);
        let mut d_logits = [0.0f32; MAX_ACTIONS];
        let d_logits = &mut d_logits[..a];
        for (k, d) in d_logits.iter_mut().enumerate() {
            let target = if k == action { 1.0 } else { 0.0 };
            *d = weight * (probabilities[k] - target);
        }
        for (b, d) in gradient.output_bias.iter_mut().zip(d_logits.iter()) {
            *b += d;
        }
        let d_hidden = &mut gradient.scratch;
        d_hidden.resize(h, 0.0);
        for j in 0..h {
            let x = hidden[j];
            if x > 0.0 {
                let w_row = &self.output_weight[j * a..(j + 1) * a];
                let g_row = &mut gradient.output_weight[j * a..(j + 1) * a];
                let mut back = 0.0;
                for k in 0..a {
                    g_row[k] += x * d_logits[k];
                    back += w_row[k] * d_logits[k];
                }
                d_hidden[j] = back;
            } else {
                d_hidden[j] = 0.0;
            }
        }
        for (b, d) in gradient.hidden_bias.iter_mut().zip(d_hidden.iter()) {
            *b += d;
        }
        for &i in active {
            let row = &mut gradient.hidden_weight[i as usize * h..(i as usize + 1) * h];
            for (g, d) in row.iter_mut().zip(d_hidden.iter()) {
                *g += d;
            }
        }
        -weight * probabilities[action].max(f32::MIN_POSITIVE).ln()
    }
}

/// The most actions [`PolicyWeights::accumulate_gradient`] supports (Pong's full set is 6).
pub const MAX_ACTIONS: usize = 18;

/// A gradient of the policy's parameters, laid out as in [`PolicyWeights`] (empty by default).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PolicyGradient {
    pub(crate) hidden_weight: Vec<f32>,
    pub(crate) hidden_bias: Vec<f32>,
    pub(crate) output_weight: Vec<f32>,
    pub(crate) output_bias: Vec<f32>,
    scratch: Vec<f32>,
}

impl PolicyGradient {
    /// A zero gradient for a policy of the sizes of `weights`.
    pub fn zeros_like(weights: &PolicyWeights) -> Self {
        Self {
            hidden_weight: vec![0.0; weights.hidden_weight.len()],
            hidden_bias: vec![0.0; weights.hidden_bias.len()],
            output_weight: vec![0.0; weights.output_weight.len()],
            output_bias: vec![0.0; weights.output_bias.len()],
            scratch: Vec::new(),
        }
    }

    /// The four parameter buffers, in the order of [`Self::values`].
    pub(crate) fn parts(&self) -> [&[f32]; 4] {
        [
            &self.hidden_weight,
            &self.hidden_bias,
            &self.output_weight,
            &self.output_bias,
        ]
    }

    pub(crate) fn parts_mut(&mut self) -> [&mut [f32]; 4] {
        [
            &mut self.hidden_weight,
            &mut self.hidden_bias,
            &mut self.output_weight,
            &mut self.output_bias,
        ]
    }

    /// Adds another gradient of the same sizes (gradients of a sum of losses add up).
    pub fn add(&mut self, other: &PolicyGradient) {
        for (mine, theirs) in self.parts_mut().into_iter().zip(other.parts()) {
            for (m, t) in mine.iter_mut().zip(theirs) {
                *m += t;
            }
        }
    }

    /// Every value, for checks (NaN guards, norms).
    pub fn values(&self) -> impl Iterator<Item = f32> + '_ {
        self.parts().into_iter().flatten().copied()
    }

    /// Sets every value to zero, keeping the buffers.
    pub fn clear(&mut self) {
        for part in self.parts_mut() {
            part.fill(0.0);
        }
    }

    /// The L2 norm over every parameter (NaN or infinite if any value is).
    pub fn norm(&self) -> f64 {
        self.parts()
            .into_iter()
            .map(sum_of_squares)
            .sum::<f64>()
            .sqrt()
    }

    /// Multiplies every value by `factor`.
    pub fn scale(&mut self, factor: f32) {
        for v in self.parts_mut().into_iter().flatten() {
            *v *= factor;
        }
    }

    /// The gradient as Burn's optimizers take it, keyed by `policy`'s parameter ids.
    pub fn to_params<B: AutodiffBackend>(&self, policy: &Policy<B>) -> GradientsParams {
        let mut params = GradientsParams::new();
        self.register_into(policy, &mut params);
        params
    }

    /// Registers the gradient into `params`, keyed by `policy`'s parameter ids.
    pub(crate) fn register_into<B: AutodiffBackend>(
        &self,
        policy: &Policy<B>,
        params: &mut GradientsParams,
    ) {
        let device = policy.hidden.weight.device();
        let [inputs, hidden] = policy.hidden.weight.dims();
        let [_, actions] = policy.output.weight.dims();
        let tensor2 = |v: &Vec<f32>, shape: [usize; 2]| {
            Tensor::<B::InnerBackend, 2>::from_data(TensorData::new(v.clone(), shape), &device)
        };
        let tensor1 = |v: &Vec<f32>| {
            Tensor::<B::InnerBackend, 1>::from_data(TensorData::new(v.clone(), [v.len()]), &device)
        };
        params.register(
            policy.hidden.weight.id,
            tensor2(&self.hidden_weight, [inputs, hidden]),
        );
        params.register(
            policy.output.weight.id,
            tensor2(&self.output_weight, [hidden, actions]),
        );
        if let Some(b) = &policy.hidden.bias {
            params.register(b.id, tensor1(&self.hidden_bias));
        }
        if let Some(b) = &policy.output.bias {
            params.register(b.id, tensor1(&self.output_bias));
        }
    }
}
