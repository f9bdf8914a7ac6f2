//! The written-out gradient of PPO's loss for one sample
//! ([`ActorCriticWeights::accumulate_ppo_gradient`]): its derivatives at the logits and V,
//! backpropagated through both heads' layers by hand; `minibatch.rs` reuses the steps.

use super::forward::{with_actions, Actions, ConstActions};
use super::{Activations, ActorCriticGradient, ActorCriticWeights};
use crate::backward::MAX_ACTIONS;
use crate::{PpoLoss, PpoSample, PpoTerms};

impl ActorCriticWeights {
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
    pub(super) fn derivatives(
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
    pub(super) fn hidden_derivatives(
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
    pub(super) fn add_output_share(
        &self,
        share: &mut OutputShare,
        hidden: &Hidden,
        at_output: &AtOutput,
    ) {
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

/// The part of a gradient that [`ActorCriticWeights::add_output_layers`] writes for the
/// policy's hidden units `units` and the value's own `value_units`: one thread's share of a
/// minibatch's. One share holds the output biases.
pub(super) struct OutputShare<'a> {
    pub(super) units: std::ops::Range<usize>,
    pub(super) value_units: std::ops::Range<usize>,
    /// The policy's output weights of `units` (a row of one per action each) and their
    /// first-layer biases.
    pub(super) output_weight: &'a mut [f32],
    pub(super) hidden_bias: &'a mut [f32],
    /// The value's output weights of the units it reads among `units` (shared) or
    /// `value_units` (its own), and its first-layer biases of `value_units` (none when shared).
    pub(super) value_output_weight: &'a mut [f32],
    pub(super) value_hidden_bias: &'a mut [f32],
    /// The policy's output biases and the value's.
    pub(super) biases: Option<(&'a mut [f32], &'a mut f32)>,
}

/// One sample's derivatives of its weighted loss at the logits and at V, and its terms.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct AtOutput {
    d_logits: [f32; MAX_ACTIONS],
    d_value: f32,
    pub(super) terms: PpoTerms,
}

/// One sample's hidden activations (after the ReLU) and the derivatives at their
/// pre-activations; the value's are empty when it reads the policy's.
pub(super) struct Hidden<'a> {
    pub(super) policy: &'a [f32],
    pub(super) value: &'a [f32],
    pub(super) d_policy: &'a [f32],
    pub(super) d_value: &'a [f32],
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
