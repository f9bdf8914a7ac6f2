//! [`ActorCriticGradient`], the gradient of both heads that the written-out backpropagation
//! adds to, keeping the first-layer rows it touched so that clearing it and its norm read only
//! those; and its ways in from Burn's autodiff and out to Burn's optimizers.

use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;

use super::backward::OutputShare;
use super::{minibatch, Activations, ActorCritic, ActorCriticWeights};
use crate::backward::PolicyGradient;
use crate::reductions::{sum_of_squares, sum_of_squares_of_rows};
use crate::split::split_off_front;

/// A gradient of a value head's parameters, laid out as in [`ValueWeights`].
///
/// [`ValueWeights`]: super::ValueWeights
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ValueGradient {
    pub(super) hidden_weight: Vec<f32>,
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
    pub(super) touched: TouchedRows,
    pub(super) activations: Activations,
    pub(super) d_hidden: Vec<f32>,
    pub(super) d_value_hidden: Vec<f32>,
    pub(super) minibatch: minibatch::MinibatchScratch,
}

/// The first-layer rows a gradient has been added to since it was last cleared: an update
/// touches a few thousand of the 19,200 rows, and clearing the gradient and taking its norm
/// need pass over no others (those are 0).
#[derive(Debug, Clone, Default)]
pub(super) struct TouchedRows {
    /// Every row added to, once each.
    rows: Vec<u32>,
    /// Bit i of word i / 64 set: row i is in `rows`.
    seen: Vec<u64>,
    /// Rows were written without being listed (Burn's autodiff gradient): any may be non-zero.
    pub(super) everything: bool,
}

impl TouchedRows {
    pub(super) fn add(&mut self, active: &[u32]) {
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
    /// A zero gradient for a network of the sizes of `weights`.
    pub fn zeros_like(weights: &ActorCriticWeights) -> Self {
        let v = &weights.value;
        Self {
            policy: PolicyGradient::zeros_like(&weights.policy),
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

    /// Every value, laid out as [`ActorCriticWeights::parts_mut`].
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
    pub(super) fn output_shares(&mut self, count: usize) -> Vec<OutputShare<'_>> {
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
