//! The policy's weights copied out of Burn, for choosing actions one step at a time.
//!
//! Sampling an action needs no autodiff graph and touches only the ~40 weight rows of the
//! active inputs; doing it in plain Rust avoids creating tensors on every emulator step
//! (and, on an accelerator backend, a device round trip per step). [`Policy::snapshot`]
//! copies the weights once per update; the tests check it against the Burn forward.

use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;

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
    // `* 1.0` makes a tensor that owns its buffer, which `into_data` can hand over whole; the
    // parameter's own tensor is shared with the module, and reading it out goes element by
    // element (about 15 times slower on ndarray for the 1.28 M first-layer weights).
    let data = (tensor * 1.0).into_data();
    let data = if data.dtype == burn::tensor::DType::F32 {
        data
    } else {
        data.convert::<f32>()
    };
    data.into_vec().expect("f32 data")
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

    pub fn hidden_size(&self) -> usize {
        self.hidden_size
    }

    /// Number of inputs.
    pub fn input_size(&self) -> usize {
        self.hidden_weight.len() / self.hidden_size
    }

    /// Whether every parameter is a finite number.
    pub fn is_finite(&self) -> bool {
        [
            &self.hidden_weight,
            &self.hidden_bias,
            &self.output_weight,
            &self.output_bias,
        ]
        .iter()
        .all(|v| all_finite(v))
    }

    /// The first-layer weights of hidden unit `neuron`, one per input (an 80 x 80 image for Pong).
    pub fn input_weights(&self, neuron: usize) -> Vec<f32> {
        assert!(neuron < self.hidden_size, "no hidden unit {neuron}");
        self.hidden_weight
            .iter()
            .skip(neuron)
            .step_by(self.hidden_size)
            .copied()
            .collect()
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
        scratch.hidden.resize(self.hidden_size, 0.0);
        self.forward_into(active, &mut scratch.hidden, out);
    }

    /// The forward pass of one observation: the hidden activations (after the ReLU) into
    /// `hidden` (`hidden_size` long) and the action probabilities into `probabilities`.
    pub fn forward_into(&self, active: &[u32], hidden: &mut [f32], probabilities: &mut [f32]) {
        let h = self.hidden_size;
        hidden.copy_from_slice(&self.hidden_bias);
        for &i in active {
            let row = &self.hidden_weight[i as usize * h..(i as usize + 1) * h];
            for (acc, w) in hidden.iter_mut().zip(row) {
                *acc += w;
            }
        }
        probabilities.copy_from_slice(&self.output_bias);
        for (j, x) in hidden.iter_mut().enumerate() {
            *x = x.max(0.0);
            if *x > 0.0 {
                let row = &self.output_weight[j * self.num_actions..(j + 1) * self.num_actions];
                for (logit, w) in probabilities.iter_mut().zip(row) {
                    *logit += *x * w;
                }
            }
        }
        softmax_in_place(probabilities);
    }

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

/// The most actions [`PolicySnapshot::accumulate_gradient`] supports (Pong's full set is 6).
pub const MAX_ACTIONS: usize = 18;

/// A gradient of the policy's parameters, laid out as in [`PolicySnapshot`] (empty by default).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PolicyGradient {
    hidden_weight: Vec<f32>,
    hidden_bias: Vec<f32>,
    output_weight: Vec<f32>,
    output_bias: Vec<f32>,
    scratch: Vec<f32>,
}

impl PolicyGradient {
    /// A zero gradient for a policy of `snapshot`'s sizes.
    pub fn zeros_like(snapshot: &PolicySnapshot) -> Self {
        Self {
            hidden_weight: vec![0.0; snapshot.hidden_weight.len()],
            hidden_bias: vec![0.0; snapshot.hidden_bias.len()],
            output_weight: vec![0.0; snapshot.output_weight.len()],
            output_bias: vec![0.0; snapshot.output_bias.len()],
            scratch: Vec::new(),
        }
    }

    /// The four parameter buffers, in the order of [`Self::values`].
    fn parts(&self) -> [&[f32]; 4] {
        [
            &self.hidden_weight,
            &self.hidden_bias,
            &self.output_weight,
            &self.output_bias,
        ]
    }

    fn parts_mut(&mut self) -> [&mut [f32]; 4] {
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
        let device = policy.hidden.weight.device();
        let [inputs, hidden] = policy.hidden.weight.dims();
        let [_, actions] = policy.output.weight.dims();
        let tensor2 = |v: &Vec<f32>, shape: [usize; 2]| {
            Tensor::<B::InnerBackend, 2>::from_data(TensorData::new(v.clone(), shape), &device)
        };
        let tensor1 = |v: &Vec<f32>| {
            Tensor::<B::InnerBackend, 1>::from_data(TensorData::new(v.clone(), [v.len()]), &device)
        };
        let mut params = GradientsParams::new();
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
        params
    }
}

/// Lanes of the reductions below: independent partial sums let the compiler use SIMD, where
/// one running sum would serialise 1.28 M additions (about 1 ms per update).
const LANES: usize = 16;

/// Sum of squares, in `LANES` partial f32 sums over blocks, each block added in f64.
fn sum_of_squares(values: &[f32]) -> f64 {
    values
        .chunks(LANES * 256)
        .map(|block| {
            let mut lanes = [0.0f32; LANES];
            let mut chunks = block.chunks_exact(LANES);
            for chunk in &mut chunks {
                for (lane, &x) in lanes.iter_mut().zip(chunk) {
                    *lane += x * x;
                }
            }
            let rest: f32 = chunks.remainder().iter().map(|x| x * x).sum();
            lanes.iter().map(|&l| l as f64).sum::<f64>() + rest as f64
        })
        .sum()
}

/// Whether every value is finite: `x * 0` is 0 for finite `x` and NaN for infinite or NaN
/// `x`, so a sum of them is 0 exactly when all are finite, and it vectorises.
fn all_finite(values: &[f32]) -> bool {
    let mut lanes = [0.0f32; LANES];
    let mut chunks = values.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (lane, &x) in lanes.iter_mut().zip(chunk) {
            *lane += x * 0.0;
        }
    }
    lanes.iter().all(|l| *l == 0.0) && chunks.remainder().iter().all(|x| x.is_finite())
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

#[cfg(test)]
mod reductions {
    use super::*;

    fn values(n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 7.0)
            .collect()
    }

    #[test]
    fn sum_of_squares_matches_the_plain_sum_for_any_length() {
        assert_eq!(sum_of_squares(&[]), 0.0);
        assert_eq!(sum_of_squares(&[3.0, 4.0]), 25.0);
        for n in [1, 15, 16, 17, 4095, 4096, 4097, 1_280_000] {
            let v = values(n);
            let plain: f64 = v.iter().map(|&x| (x as f64) * (x as f64)).sum();
            let ours = sum_of_squares(&v);
            assert!(
                (ours - plain).abs() <= 1e-6 * plain,
                "n = {n}: {ours} vs {plain}"
            );
        }
    }

    #[test]
    fn all_finite_finds_any_infinite_or_nan_value() {
        assert!(all_finite(&[]));
        for n in [1, 15, 16, 17, 100] {
            let v = values(n);
            assert!(all_finite(&v));
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                for at in [0, n / 2, n - 1] {
                    let mut w = v.clone();
                    w[at] = bad;
                    assert!(!all_finite(&w), "n = {n}, {bad} at {at}");
                }
            }
        }
    }
}
