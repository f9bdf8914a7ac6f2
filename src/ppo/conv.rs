//! The convolutional network in A2C and PPO: its minibatch loss differentiated by Burn's
//! autodiff; its rollouts are played by [`crate::conv::ConvSampler`].

use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::Tensor;
use model::{ppo_loss, ConvPolicy, ConvPolicyConfig, PpoLoss, PpoTargets, PpoTerms};

use super::{Learner, Minibatch};
use crate::agent::{ConvAgent, NotFinite};
use crate::config::GradientPath;
use crate::conv::{pixels, ConvSampler};

/// The mean loss over a minibatch through the network, to differentiate; with the terms'
/// means.
pub fn minibatch_loss<B: Backend>(
    network: &ConvPolicy<B>,
    config: &ConvPolicyConfig,
    minibatch: &Minibatch,
    loss: &PpoLoss,
) -> (Tensor<B, 1>, PpoTerms) {
    let device = network.hidden.weight.device();
    let input = pixels(config, minibatch.observations.iter().copied(), &device);
    let (logits, values) = network.logits_and_values(input);
    let targets = PpoTargets::new(&minibatch.samples, &device);
    ppo_loss(logits, values, &targets, loss)
}

impl<B: AutodiffBackend> Learner for ConvAgent<B> {
    type Rollout = ConvSampler<B::InnerBackend>;

    fn rollout_policy(&self) -> Self::Rollout {
        ConvSampler::new(self.inference_network())
    }

    /// Always Burn's autodiff (the config refuses a written gradient for this network).
    fn step(
        &mut self,
        learning_rate: f64,
        minibatch: &Minibatch,
        loss: &PpoLoss,
        _gradient: GradientPath,
    ) -> Result<(PpoTerms, f64), NotFinite> {
        let config = self.network().config();
        self.step_autodiff(learning_rate, |network| {
            minibatch_loss(network, &config, minibatch, loss)
        })
    }
}
