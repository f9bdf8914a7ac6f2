//! The policy and its value head trained together (A2C, PPO), stepped in place.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result};
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;
use model::{
    ActorCritic, ActorCriticGradient, ActorCriticWeights, InPlaceOptimizer, InPlaceRule, Policy,
    PolicyWeights, PpoSample, Value,
};

use super::{NotFinite, StepGuard};
use crate::checkpoint::Checkpointed;
use crate::config::{OptimizerKind, ADAM_BETAS, ADAM_EPSILON, RMSPROP_DECAY, RMSPROP_EPSILON};

/// The policy and its value head being trained together (A2C, PPO), their optimizer, and
/// their weights. As [`super::PolicyAgent`], but the learning rate is given with each step (it
/// is annealed), the gradient is of both heads, and the optimizer steps the weights in place
/// ([`InPlaceOptimizer`], Burn's Adam or RMSProp done in one pass): these algorithms take many
/// steps per rollout, where Burn's own optimizer would cost several times the rollout on a
/// CPU. Burn modules are made from the weights to save and evaluate them.
///
/// Within an update the first-layer rows a step's gradient leaves at zero take that step
/// later ([`InPlaceOptimizer::step_deferred`]): when a minibatch's forward passes read them,
/// or at the end of [`ActorCriticAgent::update`], which must come before the weights are read.
pub struct ActorCriticAgent<B: AutodiffBackend> {
    /// The weights, shared with the emulators' threads during a rollout.
    weights: Arc<ActorCriticWeights>,
    optimizer: InPlaceOptimizer,
    /// The step's gradient, reused.
    gradient: ActorCriticGradient,
    guard: StepGuard,
    /// Threads an optimizer step, and the gradient before it, are split over.
    threads: usize,
    device: B::Device,
}

/// The weights a step's gradient reads.
#[derive(Debug, Clone, Copy)]
enum Reads<'a> {
    /// The first-layer rows of these samples' active inputs, and every other parameter.
    ActiveInputs(&'a [PpoSample<'a>]),
    /// Every weight (a Burn module made from them).
    Everything,
}

impl<B: AutodiffBackend> ActorCriticAgent<B> {
    pub fn new(
        model: ActorCritic<B>,
        kind: OptimizerKind,
        max_grad_norm: Option<f64>,
        device: &B::Device,
    ) -> Self {
        let weights = model.weights();
        Self {
            gradient: ActorCriticGradient::zeros_like(&weights),
            optimizer: InPlaceOptimizer::new(in_place_rule(kind), &weights),
            weights: Arc::new(weights),
            guard: StepGuard { max_grad_norm },
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            device: device.clone(),
        }
    }

    /// The current network as a Burn module.
    pub fn model(&self) -> ActorCritic<B::InnerBackend> {
        self.shared_weights().to_module(&self.device)
    }

    /// Threads an optimizer step, and the gradient before it, are split over.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The current weights, to share with the emulators' threads.
    pub fn shared_weights(&self) -> &Arc<ActorCriticWeights> {
        assert!(
            self.optimizer.is_up_to_date(),
            "the weights are read only after an update's steps are over"
        );
        &self.weights
    }

    /// An update's optimizer steps, `steps`, then every weight brought up to date (the rows
    /// whose steps were deferred), so that the weights can be read.
    pub fn update<T>(
        &mut self,
        steps: impl FnOnce(&mut Self) -> Result<T, NotFinite>,
    ) -> Result<T, NotFinite> {
        let done = steps(self)?;
        self.end_update()?;
        Ok(done)
    }

    /// Brings every weight up to date after an update's steps, before the weights are read.
    fn end_update(&mut self) -> Result<(), NotFinite> {
        let weights = Arc::make_mut(&mut self.weights);
        StepGuard::check(self.optimizer.catch_up(weights, self.threads))
    }

    /// Replaces the weights with `model`'s and the optimizer's state with the one saved at
    /// `optimizer`.
    pub fn restore(&mut self, model: ActorCritic<B::InnerBackend>, optimizer: &Path) -> Result<()> {
        self.optimizer = self
            .optimizer
            .load::<B::InnerBackend>(optimizer, &self.device)?;
        self.weights = Arc::new(model.weights());
        Ok(())
    }

    /// One optimizer step with `learning_rate` along the gradient that `gradient_of` writes
    /// for `samples` from the current weights into a zeroed buffer, returning what it returns
    /// (the loss terms, whose total loss is checked) and the gradient's norm before clipping.
    /// Guarded as every agent's step is, over both heads' gradient.
    pub fn step_on<T>(
        &mut self,
        learning_rate: f64,
        samples: &[PpoSample],
        gradient_of: impl FnOnce(&ActorCriticWeights, &mut ActorCriticGradient) -> (f32, T),
    ) -> Result<(T, f64), NotFinite> {
        self.step(learning_rate, Reads::ActiveInputs(samples), gradient_of)
    }

    /// [`ActorCriticAgent::step_on`] with the gradient from Burn's autodiff: `loss_of` gives
    /// the loss of the network made from the current weights on the agent's backend (and what
    /// it returns besides), whose backward pass is the gradient, guarded and stepped as the
    /// written-out one is.
    pub fn step_autodiff<T>(
        &mut self,
        learning_rate: f64,
        loss_of: impl FnOnce(&ActorCritic<B>) -> (Tensor<B, 1>, T),
    ) -> Result<(T, f64), NotFinite> {
        let device = self.device.clone();
        self.step(learning_rate, Reads::Everything, |weights, gradient| {
            let model = weights.to_module::<B>(&device);
            let (loss, out) = loss_of(&model);
            let value = loss.clone().into_scalar().elem::<f32>();
            gradient.add_autodiff(&model, &loss.backward());
            (value, out)
        })
    }

    /// The step of both: the weights `reads` names brought up to date first.
    fn step<T>(
        &mut self,
        learning_rate: f64,
        reads: Reads,
        gradient_of: impl FnOnce(&ActorCriticWeights, &mut ActorCriticGradient) -> (f32, T),
    ) -> Result<(T, f64), NotFinite> {
        // The emulators have let go of the weights between rollouts, so this does not copy.
        let weights = Arc::make_mut(&mut self.weights);
        StepGuard::check(match reads {
            Reads::ActiveInputs(samples) => {
                let active = samples.iter().map(|s| s.active);
                self.optimizer
                    .catch_up_inputs(weights, active, self.threads)
            }
            Reads::Everything => self.optimizer.catch_up(weights, self.threads),
        })?;
        let mut gradient = std::mem::take(&mut self.gradient);
        gradient.clear();
        let (loss, out) = gradient_of(&self.weights, &mut gradient);
        let norm = gradient.norm();
        let result = self.guard.clip(&[loss], norm).and_then(|factor| {
            let weights = Arc::make_mut(&mut self.weights);
            let scale = factor.unwrap_or(1.0);
            StepGuard::check(self.optimizer.step_deferred(
                learning_rate,
                weights,
                &gradient,
                scale,
                self.threads,
            ))
        });
        self.gradient = gradient;
        result.map(|()| (out, norm))
    }

    /// The current policy without autodiff, for evaluation and saving.
    pub fn inference_policy(&self) -> Policy<B::InnerBackend> {
        self.model().policy
    }
}

/// A2C's and PPO's checkpoint: the policy, its value head and the optimizer's state of both.
impl<B: AutodiffBackend> Checkpointed for ActorCriticAgent<B> {
    type Backend = B;

    fn write_files(&self, dir: &Path) -> Result<Vec<&'static str>> {
        let model = self.model();
        model.policy.save(&dir.join("model"))?;
        model.value.save(&dir.join("value.mpk"))?;
        self.optimizer
            .save::<B::InnerBackend>(&dir.join("optimizer.mpk"), &self.device)?;
        Ok(vec![
            "model.mpk",
            "model.json",
            "value.mpk",
            "optimizer.mpk",
        ])
    }

    fn read_files(&mut self, dir: &Path, device: &B::Device) -> Result<()> {
        let like = self.model();
        let policy =
            Policy::load_with_config(&dir.join("model.mpk"), &like.policy.config(), device)?;
        let value = Value::load_like(like.value, &dir.join("value.mpk"), device)?;
        let path = dir.join("optimizer.mpk");
        self.restore(ActorCritic { policy, value }, &path)
            .with_context(|| format!("{} is unreadable", path.display()))
    }

    fn save_policy(&self, path: &Path) -> Result<()> {
        self.inference_policy().save(path)?;
        Ok(())
    }

    fn evaluation_policy(&self) -> Option<&PolicyWeights> {
        Some(&self.shared_weights().policy)
    }
}

/// The in-place form of the optimizer `kind`, with the constants Burn's is made with.
fn in_place_rule(kind: OptimizerKind) -> InPlaceRule {
    match kind {
        OptimizerKind::Adam => InPlaceRule::Adam {
            beta_1: ADAM_BETAS.0,
            beta_2: ADAM_BETAS.1,
            epsilon: ADAM_EPSILON,
        },
        OptimizerKind::Rmsprop => InPlaceRule::RmsProp {
            alpha: RMSPROP_DECAY,
            epsilon: RMSPROP_EPSILON,
        },
    }
}
