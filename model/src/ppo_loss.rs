//! PPO's loss as Burn tensors, for the autodiff path: from any network's action logits and
//! values, so that a network with no written-out gradient ([`crate::ConvPolicy`], or a user's
//! own module) trains with A2C and PPO through Burn's autodiff on any backend. The terms are
//! those of [`crate::ActorCriticWeights::accumulate_ppo_gradient`], as CleanRL's
//! `ppo_atari.py` writes them; the tests hold the two to each other. The loss's settings, a
//! sample and its terms ([`PpoLoss`], [`PpoSample`], [`PpoTerms`]) serve both paths.

use burn::prelude::*;
use burn::tensor::activation::log_softmax;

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
