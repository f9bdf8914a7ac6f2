//! The policy's weights copied out of Burn, for choosing actions one step at a time.
//!
//! Sampling an action needs no autodiff graph and touches only the ~40 weight rows of the
//! active inputs; doing it in plain Rust avoids creating tensors on every emulator step
//! (and, on an accelerator backend, a device round trip per step). [`Policy::weights`]
//! copies the weights once per update; the tests check it against the Burn forward.

use burn::prelude::*;

use crate::reductions::all_finite;
use crate::Policy;

/// A read-only copy of a [`Policy`]'s parameters on the CPU. `Send + Sync`.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyWeights {
    pub(crate) hidden_size: usize,
    pub(crate) num_actions: usize,
    /// `[input_size, hidden_size]`, a row per input.
    pub(crate) hidden_weight: Vec<f32>,
    pub(crate) hidden_bias: Vec<f32>,
    /// `[hidden_size, num_actions]`.
    pub(crate) output_weight: Vec<f32>,
    pub(crate) output_bias: Vec<f32>,
}

pub(crate) fn values<B: Backend, const D: usize>(tensor: Tensor<B, D>) -> Vec<f32> {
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
    pub fn weights(&self) -> PolicyWeights {
        let config = self.config();
        let bias = |b: &Option<burn::module::Param<Tensor<B, 1>>>, n| match b {
            Some(b) => values(b.val()),
            None => vec![0.0; n],
        };
        PolicyWeights {
            hidden_size: config.hidden_size,
            num_actions: config.num_actions,
            hidden_weight: values(self.hidden.weight.val()),
            hidden_bias: bias(&self.hidden.bias, config.hidden_size),
            output_weight: values(self.output.weight.val()),
            output_bias: bias(&self.output.bias, config.num_actions),
        }
    }
}

/// Reusable buffers for [`PolicyWeights::probabilities_into`].
#[derive(Debug, Default, Clone)]
pub struct Scratch {
    hidden: Vec<f32>,
}

impl PolicyWeights {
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
    /// `hidden` (`hidden_size` long) and the action probabilities into `probabilities`. A NaN
    /// among the weights it uses (the active inputs' rows, the biases, the output weights of
    /// active hidden units) makes every probability NaN.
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
            // The ReLU, keeping NaN (one unordered comparison: `x > 0` or NaN): a NaN weight
            // must give NaN probabilities, which the update's checks catch, not a quiet 0.
            if *x > 0.0 || x.is_nan() {
                let row = &self.output_weight[j * self.num_actions..(j + 1) * self.num_actions];
                for (logit, w) in probabilities.iter_mut().zip(row) {
                    *logit += *x * w;
                }
            } else {
                *x = 0.0;
            }
        }
        softmax_in_place(probabilities);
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

#[cfg(test)]
mod tests {
    use burn::backend::NdArray;

    use crate::PolicyConfig;

    fn weights() -> super::PolicyWeights {
        PolicyConfig::new()
            .with_input_size(6)
            .with_hidden_size(4)
            .init::<NdArray>(3, &Default::default())
            .weights()
    }

    #[test]
    fn nan_weights_give_nan_probabilities() {
        let active = [1, 4];
        let good = weights();
        assert!(good.probabilities(&active).iter().all(|p| p.is_finite()));
        let (h, a) = (good.hidden_size, good.num_actions);
        // Each kind of parameter the forward reads, poisoned one value at a time: weights of
        // an active input (whichever way its unit goes, as the ReLU would hide it at <= 0),
        // hidden biases, output weights of a unit that is on, output biases.
        let mut cases: Vec<(&str, super::PolicyWeights)> = Vec::new();
        for j in 0..h {
            let mut s = good.clone();
            s.hidden_weight[active[1] as usize * h + j] = f32::NAN;
            cases.push(("hidden weight", s));
            let mut s = good.clone();
            s.hidden_bias[j] = f32::NAN;
            cases.push(("hidden bias", s));
        }
        let mut hidden = vec![0.0; h];
        good.forward_into(&active, &mut hidden, &mut vec![0.0; a]);
        let on = hidden.iter().position(|&x| x > 0.0).expect("a unit is on");
        let mut s = good.clone();
        s.output_weight[on * a] = f32::NAN;
        cases.push(("output weight", s));
        let mut s = good.clone();
        s.output_bias[a - 1] = f32::NAN;
        cases.push(("output bias", s));
        for (what, s) in cases {
            let p = s.probabilities(&active);
            assert!(p.iter().all(|p| p.is_nan()), "NaN {what}: {p:?}");
            assert!(!s.is_finite());
        }
    }
}
