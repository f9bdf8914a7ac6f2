//! The paper's agent: the policy alone (REINFORCE), Burn's optimizer with its state, and a copy
//! of its weights for sampling.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result};
use burn::module::AutodiffModule;
use burn::optim::GradientsParams;
use burn::tensor::backend::AutodiffBackend;
use model::{Policy, PolicyGradient, PolicyWeights};

use super::{AgentOptimizer, NotFinite, StepGuard};
use crate::checkpoint::{read_optimizer_state, Checkpointed, CHECKPOINT_FILES};
use crate::config::OptimizerKind;
use crate::files::write_atomically;

/// The policy being trained, its optimizer, and a copy of its weights for sampling.
pub struct PolicyAgent<B: AutodiffBackend> {
    /// Always `Some` but during an optimizer step, which takes the policy by value so that the
    /// backend may update parameters it solely owns in place.
    policy: Option<Policy<B>>,
    optimizer: AgentOptimizer<B, Policy<B>>,
    kind: OptimizerKind,
    /// Always the weights of `policy`: refreshed after every change; shared with the sampling
    /// threads.
    weights: Arc<PolicyWeights>,
    /// The update's gradient, reused so that no update allocates or faults in 5 MB.
    gradient: PolicyGradient,
    learning_rate: f64,
    guard: StepGuard,
}

impl<B: AutodiffBackend> PolicyAgent<B> {
    /// An agent with the paper's optimizer (Adam) and no gradient clipping.
    pub fn new(policy: Policy<B>, learning_rate: f64) -> Self {
        Self::with_optimizer(policy, learning_rate, OptimizerKind::Adam, None)
    }

    pub fn with_optimizer(
        policy: Policy<B>,
        learning_rate: f64,
        kind: OptimizerKind,
        max_grad_norm: Option<f64>,
    ) -> Self {
        let weights = policy.weights();
        Self {
            gradient: PolicyGradient::zeros_like(&weights),
            weights: Arc::new(weights),
            policy: Some(policy),
            optimizer: AgentOptimizer::new(kind),
            kind,
            learning_rate,
            guard: StepGuard { max_grad_norm },
        }
    }

    pub fn policy(&self) -> &Policy<B> {
        self.policy
            .as_ref()
            .expect("the policy is back after each step")
    }

    /// The current weights, for sampling actions.
    pub fn weights(&self) -> &PolicyWeights {
        &self.weights
    }

    /// The current weights, to share with other threads.
    pub fn shared_weights(&self) -> &Arc<PolicyWeights> {
        &self.weights
    }

    /// Replaces the policy and the optimizer's state with saved ones.
    pub fn restore(
        &mut self,
        policy: Policy<B>,
        optimizer_state: Vec<u8>,
        device: &B::Device,
    ) -> Result<()> {
        self.optimizer.restore(self.kind, optimizer_state, device)?;
        self.weights = Arc::new(policy.weights());
        self.policy = Some(policy);
        Ok(())
    }

    /// One optimizer step along the gradient that `gradient_of` writes, from the current
    /// weights into a zeroed buffer, while returning the losses it is of. A loss, gradient or
    /// resulting parameter that is not a finite number is an error: the step is not taken, or
    /// the agent must be dropped.
    pub fn step_with(
        &mut self,
        gradient_of: impl FnOnce(&PolicyWeights, &mut PolicyGradient) -> Vec<f32>,
    ) -> Result<Vec<f32>, NotFinite> {
        let mut gradient = std::mem::take(&mut self.gradient);
        gradient.clear();
        let losses = gradient_of(&self.weights, &mut gradient);
        let result = self
            .guard
            .clip(&losses, gradient.norm())
            .and_then(|factor| {
                if let Some(factor) = factor {
                    gradient.scale(factor);
                }
                self.apply(&gradient);
                StepGuard::check(self.weights.is_finite())
            });
        self.gradient = gradient;
        result.map(|()| losses)
    }

    /// One optimizer step along the gradients that `loss_and_gradient` computes with Burn's
    /// autodiff through the policy module, returning its losses; guarded as
    /// [`PolicyAgent::step_with`] is.
    pub fn step_autodiff(
        &mut self,
        loss_and_gradient: impl FnOnce(&Policy<B>) -> (Vec<f32>, GradientsParams),
    ) -> Result<Vec<f32>, NotFinite> {
        let (losses, gradients) = loss_and_gradient(self.policy());
        let policy = self
            .policy
            .take()
            .expect("the policy is back after each step");
        let (policy, stepped) =
            self.optimizer
                .guarded_step(self.guard, self.learning_rate, policy, &losses, gradients);
        if stepped.is_ok() {
            self.weights = Arc::new(policy.weights());
        }
        self.policy = Some(policy);
        stepped?;
        StepGuard::check(self.weights.is_finite()).map(|()| losses)
    }

    /// One optimizer step along `gradient`, unguarded.
    pub fn apply(&mut self, gradient: &PolicyGradient) {
        let policy = self
            .policy
            .take()
            .expect("the policy is back after each step");
        let params = gradient.to_params(&policy);
        let policy = self.optimizer.step(self.learning_rate, policy, params);
        self.weights = Arc::new(policy.weights());
        self.policy = Some(policy);
    }

    /// The current policy without autodiff, for evaluation and saving.
    pub fn inference_policy(&self) -> Policy<B::InnerBackend> {
        self.policy().valid()
    }
}

/// REINFORCE's checkpoint: the policy and the optimizer's state.
impl<B: AutodiffBackend> Checkpointed for PolicyAgent<B> {
    type Backend = B;

    fn write_files(&self, dir: &Path) -> Result<Vec<&'static str>> {
        self.inference_policy().save(&dir.join("model"))?;
        write_atomically(&dir.join("optimizer.mpk"), &self.optimizer.state_bytes()?)?;
        Ok(CHECKPOINT_FILES.to_vec())
    }

    fn read_files(&mut self, dir: &Path, device: &B::Device) -> Result<()> {
        let policy =
            Policy::<B>::load_with_config(&dir.join("model.mpk"), &self.policy().config(), device)?;
        let (path, bytes) = read_optimizer_state(dir)?;
        self.restore(policy, bytes, device)
            .with_context(|| format!("{} is unreadable", path.display()))
    }

    fn save_policy(&self, path: &Path) -> Result<()> {
        self.inference_policy().save(path)?;
        Ok(())
    }

    fn evaluation_policy(&self) -> Option<&PolicyWeights> {
        Some(self.weights())
    }
}
