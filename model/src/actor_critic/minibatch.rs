//! A minibatch's gradient taken row by row and split over threads, to the bit the gradient of
//! its samples added one after the other ([`ActorCriticWeights::accumulate_ppo_gradient`]).
//!
//! A PPO update takes 16 optimizer steps of 1,024 samples each while the emulators wait, and
//! sample by sample each step read and wrote some 45 first-layer rows per sample, scattered
//! over 15 MB of weights and as much gradient: bound by memory, not by arithmetic. Here each
//! first-layer row active in the minibatch is read once for the forward passes and its
//! gradient written once, its samples' sums kept in cache meanwhile. The work is split in
//! three so that every sum keeps its order:
//!
//! 1. the forward passes, loss and derivatives at the hidden layers: the samples split over
//!    the threads, the first layers added row after row (each sample's active inputs come in
//!    ascending order, so each sample's sum adds its rows in the order its forward pass would);
//! 2. the output layers' and biases' gradients (a few hundred values a sample), and the loss
//!    terms, added sample after sample, the hidden units split over the threads;
//! 3. the first-layer rows' gradients, each row adding its samples in their order: the rows
//!    split over the threads at the rows that share the work out evenly.

use super::backward::{AtOutput, Hidden, OutputShare};
use super::forward::relu_keeping_nan;
use super::*;
use crate::split::{on_threads, split_at_rows};
use crate::{PpoLoss, PpoSample, PpoTerms};

/// What the threads of a minibatch step write and read, reused from step to step.
#[derive(Debug, Clone, Default)]
pub(super) struct MinibatchScratch {
    /// Each sample's derivatives at the logits and V, and its terms.
    at_output: Vec<AtOutput>,
    /// Each sample's policy hidden units (after the ReLU), then the derivatives at their
    /// pre-activations.
    hidden: Vec<f32>,
    d_hidden: Vec<f32>,
    /// The same for the value's own hidden layer (empty when it reads the policy's).
    value_hidden: Vec<f32>,
    d_value_hidden: Vec<f32>,
    /// Which samples each first-layer row is active in.
    index: RowIndex,
}

/// The samples each first-layer row is active in, in ascending order.
#[derive(Debug, Clone, Default)]
struct RowIndex {
    /// Row i's samples are `samples[offsets[i]..offsets[i + 1]]`.
    offsets: Vec<u32>,
    samples: Vec<u32>,
    /// The rows active in any sample, ascending.
    rows: Vec<u32>,
    /// Where the next sample of each row goes, while building.
    next: Vec<u32>,
}

impl RowIndex {
    fn build(&mut self, samples: &[PpoSample], inputs: usize) {
        self.offsets.clear();
        self.offsets.resize(inputs + 1, 0);
        for sample in samples {
            for &i in sample.active {
                self.offsets[i as usize + 1] += 1;
            }
        }
        self.rows.clear();
        for i in 0..inputs {
            if self.offsets[i + 1] > 0 {
                self.rows.push(i as u32);
            }
            self.offsets[i + 1] += self.offsets[i];
        }
        self.samples.clear();
        self.samples.resize(self.offsets[inputs] as usize, 0);
        self.next.clear();
        self.next.extend_from_slice(&self.offsets[..inputs]);
        for (s, sample) in samples.iter().enumerate() {
            for &i in sample.active {
                let at = &mut self.next[i as usize];
                self.samples[*at as usize] = s as u32;
                *at += 1;
            }
        }
    }

    fn samples_of(&self, row: u32) -> &[u32] {
        let row = row as usize;
        &self.samples[self.offsets[row] as usize..self.offsets[row + 1] as usize]
    }

    /// The active rows within `range`.
    fn rows_in(&self, range: &std::ops::Range<u32>) -> &[u32] {
        let from = self.rows.partition_point(|&r| r < range.start);
        let to = self.rows.partition_point(|&r| r < range.end);
        &self.rows[from..to]
    }
}

impl ActorCriticWeights {
    /// Adds to `gradient` the gradient of `weight` times the PPO loss of every sample in
    /// `samples`, on `threads` threads, and returns the sum of their terms: the same values,
    /// to the bit, as [`Self::accumulate_ppo_gradient`] sample after sample.
    pub fn accumulate_ppo_minibatch(
        &self,
        gradient: &mut ActorCriticGradient,
        samples: &[PpoSample],
        loss: &PpoLoss,
        weight: f32,
        threads: usize,
    ) -> PpoTerms {
        let (h, vh) = (self.policy.hidden_size, self.value.hidden_size);
        let inputs = self.policy.hidden_weight.len() / h;
        let n = samples.len();
        let threads = threads.clamp(1, n.max(1));
        let mut scratch = std::mem::take(&mut gradient.minibatch);
        scratch.at_output.resize(n, AtOutput::default());
        scratch.hidden.resize(n * h, 0.0);
        scratch.d_hidden.resize(n * h, 0.0);
        scratch.value_hidden.resize(n * vh, 0.0);
        scratch.d_value_hidden.resize(n * vh, 0.0);
        scratch.index.build(samples, inputs);
        // Row after row is a sample's own order only if its inputs ascend; otherwise each
        // sample's forward pass is its own.
        let by_rows = samples.iter().all(|s| s.active.is_sorted());

        // 1. The forward passes and derivatives, the samples split over the threads.
        let chunk = n.div_ceil(threads).max(1);
        let index = &scratch.index;
        let work = samples
            .chunks(chunk)
            .zip(scratch.at_output.chunks_mut(chunk))
            .zip(scratch.hidden.chunks_mut(chunk * h))
            .zip(scratch.d_hidden.chunks_mut(chunk * h))
            .zip(chunks_or_empty(&mut scratch.value_hidden, chunk * vh))
            .zip(chunks_or_empty(&mut scratch.d_value_hidden, chunk * vh))
            .enumerate();
        on_threads(work, |(k, parts)| {
            let (((((samples, at_output), hidden), d_hidden), value_hidden), d_value_hidden) =
                parts;
            let rows_from = by_rows.then_some((index, k * chunk));
            forward_and_derivatives(
                self,
                rows_from,
                samples,
                (loss, weight),
                at_output,
                (hidden, value_hidden),
                (d_hidden, d_value_hidden),
            );
        });

        // 2. The small parameters and the terms, sample after sample, the hidden units split
        // over the threads.
        let terms = add_small_parameters(self, gradient, &scratch, threads);

        // 3. The first-layer rows, each adding its samples in their order, the rows split
        // where they share the work out evenly.
        let index = &scratch.index;
        gradient.touched.add(&index.rows);
        let splits = split_rows(index, inputs, threads);
        let policy_rows = split_at_rows(&mut gradient.policy.hidden_weight[..], h, &splits);
        let value_rows = split_at_rows(&mut gradient.value.hidden_weight[..], vh, &splits);
        let ranges = splits.windows(2).map(|w| w[0]..w[1]);
        let (d_hidden, d_value_hidden) = (&scratch.d_hidden, &scratch.d_value_hidden);
        on_threads(
            ranges.zip(policy_rows).zip(value_rows),
            |((range, policy), value)| {
                add_first_layer_rows(
                    index,
                    range,
                    (policy, value),
                    (d_hidden, d_value_hidden),
                    (h, vh),
                )
            },
        );
        gradient.minibatch = scratch;
        terms
    }

    /// The first layers' outputs (after the ReLU) of the samples from `first` on, as many as
    /// `hidden` holds, into `hidden` and `value_hidden`: each active row read once and added
    /// to its samples' sums in ascending row order.
    #[inline(always)]
    fn first_layers_by_row(
        &self,
        index: &RowIndex,
        first: usize,
        hidden: &mut [f32],
        value_hidden: &mut [f32],
    ) {
        let (p, v) = (&self.policy, &self.value);
        let (h, vh) = (p.hidden_size, v.hidden_size);
        let count = hidden.len() / h;
        for s in 0..count {
            hidden[s * h..(s + 1) * h].copy_from_slice(&p.hidden_bias);
            value_hidden[s * vh..(s + 1) * vh].copy_from_slice(&v.hidden_bias);
        }
        let (from, to) = (first as u32, (first + count) as u32);
        for &row in &index.rows {
            let samples = index.samples_of(row);
            let mine = &samples[samples.partition_point(|&s| s < from)..];
            let mine = &mine[..mine.partition_point(|&s| s < to)];
            if mine.is_empty() {
                continue;
            }
            let r = row as usize;
            let weights = &p.hidden_weight[r * h..(r + 1) * h];
            let value_weights = &v.hidden_weight[r * vh..(r + 1) * vh];
            for &s in mine {
                let s = (s - from) as usize;
                add_row(&mut hidden[s * h..(s + 1) * h], weights);
                add_row(&mut value_hidden[s * vh..(s + 1) * vh], value_weights);
            }
        }
        relu_keeping_nan(hidden);
        relu_keeping_nan(value_hidden);
    }
}

/// Step 1 for one thread's `samples`: their forward passes (the first layers row by row from
/// `rows_from`, the index and the first sample's place in it, or each sample's own), the
/// derivatives of `weight` times their loss at the outputs and at the hidden units'
/// pre-activations. Compiled for AVX2 too, chosen at run time (the same bits).
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn forward_and_derivatives(
    net: &ActorCriticWeights,
    rows_from: Option<(&RowIndex, usize)>,
    samples: &[PpoSample],
    (loss, weight): (&PpoLoss, f32),
    at_output: &mut [AtOutput],
    (hidden, value_hidden): (&mut [f32], &mut [f32]),
    (d_hidden, d_value_hidden): (&mut [f32], &mut [f32]),
) {
    let (h, vh) = (net.policy.hidden_size, net.value.hidden_size);
    if let Some((index, first)) = rows_from {
        net.first_layers_by_row(index, first, hidden, value_hidden);
    }
    let mut activations = Activations::default();
    for (s, sample) in samples.iter().enumerate() {
        let (own, value_own) = (s * h..(s + 1) * h, s * vh..(s + 1) * vh);
        let value = if rows_from.is_some() {
            activations.hidden.clear();
            activations.hidden.extend_from_slice(&hidden[own.clone()]);
            activations.value_hidden.clear();
            activations
                .value_hidden
                .extend_from_slice(&value_hidden[value_own.clone()]);
            net.heads(&mut activations)
        } else {
            let value = net.forward(sample.active, &mut activations);
            hidden[own.clone()].copy_from_slice(&activations.hidden);
            value_hidden[value_own.clone()].copy_from_slice(&activations.value_hidden);
            value
        };
        at_output[s] = net.derivatives(value, sample, loss, weight, &activations);
        net.hidden_derivatives(
            &activations,
            &at_output[s],
            &mut d_hidden[own],
            &mut d_value_hidden[value_own],
        );
    }
}

/// Step 2: every parameter's gradient but the first layers' weights, sample after sample, the
/// hidden units split over `threads`; returns the sum of the samples' terms.
fn add_small_parameters(
    net: &ActorCriticWeights,
    gradient: &mut ActorCriticGradient,
    scratch: &MinibatchScratch,
    threads: usize,
) -> PpoTerms {
    let mut terms = PpoTerms::default();
    for at_output in &scratch.at_output {
        terms += at_output.terms;
    }
    on_threads(gradient.output_shares(threads).into_iter(), |mut share| {
        add_output_share(net, &mut share, scratch)
    });
    terms
}

/// Step 2 for one share of the hidden units. Compiled for AVX2 too, chosen at run time (the
/// same bits).
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn add_output_share<'a>(
    net: &ActorCriticWeights,
    share: &mut OutputShare<'a>,
    scratch: &MinibatchScratch,
) {
    let (h, vh) = (net.policy.hidden_size, net.value.hidden_size);
    for (s, at_output) in scratch.at_output.iter().enumerate() {
        let hidden = Hidden {
            policy: &scratch.hidden[s * h..(s + 1) * h],
            value: &scratch.value_hidden[s * vh..(s + 1) * vh],
            d_policy: &scratch.d_hidden[s * h..(s + 1) * h],
            d_value: &scratch.d_value_hidden[s * vh..(s + 1) * vh],
        };
        net.add_output_share(share, &hidden, at_output);
    }
}

/// Step 3 for the first-layer rows in `range`: each active row's gradient (in `policy` and
/// `value`, the rows of `range`) adds its samples' derivatives in their order. Compiled for
/// AVX2 too, chosen at run time (the same bits).
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn add_first_layer_rows(
    index: &RowIndex,
    range: std::ops::Range<u32>,
    (policy, value): (&mut [f32], &mut [f32]),
    (d_hidden, d_value_hidden): (&[f32], &[f32]),
    (h, vh): (usize, usize),
) {
    for &row in index.rows_in(&range) {
        let at = (row - range.start) as usize;
        let (policy, value) = (
            &mut policy[at * h..(at + 1) * h],
            &mut value[at * vh..(at + 1) * vh],
        );
        for &s in index.samples_of(row) {
            let s = s as usize;
            add_row(policy, &d_hidden[s * h..(s + 1) * h]);
            add_row(value, &d_value_hidden[s * vh..(s + 1) * vh]);
        }
    }
}

#[inline(always)]
fn add_row(row: &mut [f32], d: &[f32]) {
    for (g, d) in row.iter_mut().zip(d) {
        *g += d;
    }
}

/// `values` in chunks of `size`, or endless empty chunks where `size` is 0 (a value head
/// without its own layer).
fn chunks_or_empty(values: &mut [f32], size: usize) -> Box<dyn Iterator<Item = &mut [f32]> + '_> {
    if size == 0 {
        Box::new(std::iter::repeat_with(|| &mut [][..]))
    } else {
        Box::new(values.chunks_mut(size))
    }
}

/// Row boundaries 0 = b_0 < ... < b_k = `inputs`, k at most `threads`, such that each range
/// holds about the same number of (row, sample) pairs: the work of adding the rows'
/// gradients.
fn split_rows(index: &RowIndex, inputs: usize, threads: usize) -> Vec<u32> {
    let total = index.samples.len() as u64;
    let mut splits = vec![0u32];
    for &row in &index.rows {
        let before = index.offsets[row as usize] as u64;
        let next = splits.len() as u64;
        if next < threads as u64 && before > 0 && before * threads as u64 >= total * next {
            splits.push(row);
        }
    }
    splits.push(inputs as u32);
    splits
}

#[cfg(test)]
mod tests;
