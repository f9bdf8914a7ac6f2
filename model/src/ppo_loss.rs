//! PPO's loss as Burn tensors, for the autodiff path: from any network's action logits and
//! values, so that a network with no written-out gradient ([`crate::ConvPolicy`], or a user's
//! own module) trains with A2C and PPO through Burn's autodiff on any backend. The terms are
//! those of [`crate::ActorCriticSnapshot::accumulate_ppo_gradient`], as CleanRL's
//! `ppo_atari.py` writes them; the tests hold the two to each other.

use burn::prelude::*;
use burn::tensor::activation::log_softmax;

use crate::{PpoLoss, PpoSample, PpoTerms};

/// A minibatch's rollout data as `[n, 1]` tensors, the loss's fixed inputs.
#[derive(Debug, Clone)]
pub struct PpoTargets<B: Backend> {
    /// a, an index into the action set.
    pub actions: Tensor<B, 2, Int>,
    /// log pi_old(a | s).
    pub old_log_probabilities: Tensor<B, 2>,
    /// V_old(s).
    pub old_values: Tensor<B, 2>,
    /// The advantages (normalised with their minibatch, or not).
    pub advantages: Tensor<B, 2>,
    /// The value targets R = A + V_old.
    pub targets: Tensor<B, 2>,
}

impl<B: Backend> PpoTargets<B> {
    /// The samples' data on `device`, a row per sample.
    pub fn new(samples: &[PpoSample], device: &B::Device) -> Self {
        let n = samples.len();
        let column = |f: fn(&PpoSample) -> f32| {
            let values: Vec<f32> = samples.iter().map(f).collect();
            Tensor::<B, 2>::from_data(TensorData::new(values, [n, 1]), device)
        };
        let actions: Vec<i64> = samples.iter().map(|s| s.action as i64).collect();
        Self {
            actions: Tensor::from_data(TensorData::new(actions, [n, 1]), device),
            old_log_probabilities: column(|s| s.old_log_probability),
            old_values: column(|s| s.old_value),
            advantages: column(|s| s.advantage),
            targets: column(|s| s.target),
        }
    }
}

/// The mean PPO loss over a minibatch from its action logits `[n, actions]` and values
/// `[n, 1]`, L = L_surrogate - c_entropy H + c_value L_value, to differentiate; with the
/// terms' means (read back from the backend) for the run's diagnostics.
pub fn ppo_loss<B: Backend>(
    logits: Tensor<B, 2>,
    values: Tensor<B, 2>,
    batch: &PpoTargets<B>,
    loss: &PpoLoss,
) -> (Tensor<B, 1>, PpoTerms) {
    let log_probabilities = log_softmax(logits, 1);
    let log_ratio = log_probabilities.clone().gather(1, batch.actions.clone())
        - batch.old_log_probabilities.clone();
    let ratio = log_ratio.clone().exp();
    let advantage = batch.advantages.clone();
    let unclipped = ratio.clone() * advantage.clone().neg();
    let (surrogate, clipped) = match loss.clip {
        Some(eps) => {
            let clipped = ratio.clone().clamp(1.0 - eps, 1.0 + eps) * advantage.neg();
            let outside = ratio
                .clone()
                .sub_scalar(1.0)
                .abs()
                .greater_elem(eps)
                .float();
            (unclipped.max_pair(clipped), Some(outside))
        }
        None => (unclipped, None),
    };
    let entropy = (log_probabilities.clone().exp() * log_probabilities)
        .sum_dim(1)
        .neg();
    let error = values.clone() - batch.targets.clone();
    let squared = error.clone() * error;
    let value_loss = match loss.value_clip {
        Some(c) => {
            let old = batch.old_values.clone();
            let clipped = old.clone() + (values - old).clamp(-c, c) - batch.targets.clone();
            squared.max_pair(clipped.clone() * clipped)
        }
        None => squared,
    } * 0.5;
    let (surrogate, entropy, value_loss) = (surrogate.mean(), entropy.mean(), value_loss.mean());
    let total = surrogate.clone() - entropy.clone() * loss.entropy_coefficient
        + value_loss.clone() * loss.value_coefficient;

    let scalar = |t: Tensor<B, 1>| t.into_scalar().elem::<f32>();
    let terms = PpoTerms {
        policy_loss: scalar(surrogate),
        value_loss: scalar(value_loss),
        entropy: scalar(entropy),
        approx_kl: scalar((ratio.sub_scalar(1.0) - log_ratio).mean()),
        clipped: clipped.map_or(0.0, |c| scalar(c.mean())),
        loss: scalar(total.clone()),
    };
    (total, terms)
}
