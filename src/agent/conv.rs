//! The convolutional network with its value head, trained through Burn's autodiff and
//! optimizer.

use std::path::Path;

use anyhow::{Context, Result};
use burn::module::AutodiffModule;
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;
use model::{ConvPolicy, PolicyWeights};

use super::{all_finite, AgentOptimizer, NotFinite, StepGuard};
use crate::checkpoint::{read_optimizer_state, Checkpointed, CHECKPOINT_FILES};
use crate::config::OptimizerKind;
use crate::files::write_atomically;

/// The convolutional policy with its value head being trained (A2C, PPO; REINFORCE trains the
/// policy alone), and Burn's optimizer with its state: the gradient of each step is Burn's
/// autodiff through the network, on the backend, guarded as every agent's step is.
pub struct ConvAgent<B: AutodiffBackend> {
    /// Always `Some` but during a step, which takes the network by value so that the backend
    /// may update the parameters it solely owns in place.
    network: Option<ConvPolicy<B>>,
    optimizer: AgentOptimizer<B, ConvPolicy<B>>,
    kind: OptimizerKind,
    guard: StepGuard,
}

impl<B: AutodiffBackend> ConvAgent<B> {
    pub fn new(network: ConvPolicy<B>, kind: OptimizerKind, max_grad_norm: Option<f64>) -> Self {
        Self {
            network: Some(network),
            optimizer: AgentOptimizer::new(kind),
            kind,
            guard: StepGuard { max_grad_norm },
        }
    }

    /// The network being trained.
    pub fn network(&self) -> &ConvPolicy<B> {
        self.network
            .as_ref()
            .expect("the network is back after each step")
    }

    /// The current network without autodiff: what the emulators play with and what is saved.
    pub fn inference_network(&self) -> ConvPolicy<B::InnerBackend> {
        self.network().valid()
    }

    /// Replaces the network and the optimizer's state with saved ones.
    pub fn restore(
        &mut self,
        network: ConvPolicy<B>,
        optimizer_state: Vec<u8>,
        device: &B::Device,
    ) -> Result<()> {
        self.optimizer.restore(self.kind, optimizer_state, device)?;
        self.network = Some(network);
        Ok(())
    }

    /// One optimizer step with `learning_rate` along the gradient of the loss that `loss_of`
    /// gives of the network (with what it returns besides), returning that and the gradient's
    /// norm before clipping. A loss, gradient or resulting parameter that is not a finite
    /// number is an error.
    pub fn step_autodiff<T>(
        &mut self,
        learning_rate: f64,
        loss_of: impl FnOnce(&ConvPolicy<B>) -> (Tensor<B, 1>, T),
    ) -> Result<(T, f64), NotFinite> {
        self.step_gradients(learning_rate, |network| {
            let (loss, out) = loss_of(network);
            let value = loss.clone().into_scalar().elem::<f32>();
            (
                value,
                GradientsParams::from_grads(loss.backward(), network),
                out,
            )
        })
    }

    /// [`ConvAgent::step_autodiff`] along gradients that `gradients_of` has already taken (of a
    /// loss summed over several backward passes, say), with that loss's value.
    pub fn step_gradients<T>(
        &mut self,
        learning_rate: f64,
        gradients_of: impl FnOnce(&ConvPolicy<B>) -> (f32, GradientsParams, T),
    ) -> Result<(T, f64), NotFinite> {
        let network = self
            .network
            .take()
            .expect("the network is back after each step");
        let (value, gradients, out) = gradients_of(&network);
        let (network, stepped) =
            self.optimizer
                .guarded_step(self.guard, learning_rate, network, &[value], gradients);
        let finite = stepped.is_err() || all_finite(&network);
        self.network = Some(network);
        let norm = stepped?;
        StepGuard::check(finite).map(|()| (out, norm))
    }
}

/// The convolutional network's checkpoint: the network with its value head and Burn's
/// optimizer state.
impl<B: AutodiffBackend> Checkpointed for ConvAgent<B> {
    type Backend = B;

    fn write_files(&self, dir: &Path) -> Result<Vec<&'static str>> {
        self.inference_network().save(&dir.join("model"))?;
        write_atomically(&dir.join("optimizer.mpk"), &self.optimizer.state_bytes()?)?;
        Ok(CHECKPOINT_FILES.to_vec())
    }

    fn read_files(&mut self, dir: &Path, device: &B::Device) -> Result<()> {
        let config = self.network().config();
        let network = ConvPolicy::<B>::load_with_config(&dir.join("model.mpk"), &config, device)?;
        let (path, bytes) = read_optimizer_state(dir)?;
        self.restore(network, bytes, device)
            .with_context(|| format!("{} is unreadable", path.display()))
    }

    fn save_policy(&self, path: &Path) -> Result<()> {
        self.inference_network().save(path)?;
        Ok(())
    }

    fn evaluation_policy(&self) -> Option<&PolicyWeights> {
        None
    }
}
