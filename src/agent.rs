//! The agent being trained: the policy, its optimizer with its state, and a copy of its
//! weights for sampling. An algorithm writes the gradient of its loss; the agent checks it,
//! clips it and takes the optimizer's step. [`ActorCriticAgent`] does the same for the policy
//! with a value head (A2C, PPO), and [`ConvAgent`] for the convolutional network, whose
//! gradient is Burn's autodiff and whose step is Burn's optimizer.

use std::path::Path;
use std::sync::Arc;

use burn::module::{AutodiffModule, ModuleVisitor, Param};
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, AdamConfig, GradientsParams, Optimizer, RmsProp, RmsPropConfig};
use burn::prelude::*;
use burn::record::{FullPrecisionSettings, NamedMpkBytesRecorder, Recorder};
use burn::tensor::backend::AutodiffBackend;
use model::{
    ActorCritic, ActorCriticGradient, ActorCriticSnapshot, ConvPolicy, InPlaceOptimizer,
    InPlaceRule, Policy, PolicyGradient, PolicySnapshot, PpoSample,
};

use crate::config::{OptimizerKind, ADAM_BETAS, ADAM_EPSILON, RMSPROP_DECAY, RMSPROP_EPSILON};

/// An update that produced a number that is not finite.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum NotFinite {
    #[error("the loss ({loss}) or its gradient is not a finite number")]
    Gradient { loss: f32 },
    #[error("a parameter of the policy became infinite or NaN after the update")]
    Parameters,
}

/// The optimizer of an agent, with its state: of the policy alone, or of another module (the
/// policy with its value head).
pub enum AgentOptimizer<B: AutodiffBackend, M: AutodiffModule<B> = Policy<B>> {
    Adam(OptimizerAdaptor<Adam, M, B>),
    RmsProp(OptimizerAdaptor<RmsProp, M, B>),
}

fn state_recorder() -> NamedMpkBytesRecorder<FullPrecisionSettings> {
    NamedMpkBytesRecorder::new()
}

impl<B: AutodiffBackend, M: AutodiffModule<B>> AgentOptimizer<B, M> {
    pub fn new(kind: OptimizerKind) -> Self {
        match kind {
            OptimizerKind::Adam => Self::Adam(
                AdamConfig::new()
                    .with_beta_1(ADAM_BETAS.0)
                    .with_beta_2(ADAM_BETAS.1)
                    .with_epsilon(ADAM_EPSILON)
                    .init(),
            ),
            OptimizerKind::Rmsprop => Self::RmsProp(
                RmsPropConfig::new()
                    .with_alpha(RMSPROP_DECAY)
                    .with_momentum(0.0)
                    .with_epsilon(RMSPROP_EPSILON)
                    .init(),
            ),
        }
    }

    fn step(&mut self, learning_rate: f64, policy: M, gradients: GradientsParams) -> M {
        match self {
            Self::Adam(o) => o.step(learning_rate, policy, gradients),
            Self::RmsProp(o) => o.step(learning_rate, policy, gradients),
        }
    }

    /// The optimizer's state as bytes (Burn's named MessagePack).
    pub fn state_bytes(&self) -> anyhow::Result<Vec<u8>> {
        let bytes = match self {
            Self::Adam(o) => state_recorder().record(o.to_record(), ()),
            Self::RmsProp(o) => state_recorder().record(o.to_record(), ()),
        };
        Ok(bytes?)
    }

    /// This optimizer with the state `bytes` hold.
    pub fn with_state_bytes(self, bytes: Vec<u8>, device: &B::Device) -> anyhow::Result<Self> {
        Ok(match self {
            Self::Adam(o) => Self::Adam(o.load_record(state_recorder().load(bytes, device)?)),
            Self::RmsProp(o) => Self::RmsProp(o.load_record(state_recorder().load(bytes, device)?)),
        })
    }
}

/// The policy being trained, its optimizer, and a copy of its weights for sampling.
pub struct Agent<B: AutodiffBackend> {
    /// Always `Some` but during an optimizer step, which takes the policy by value so that the
    /// backend may update parameters it solely owns in place.
    policy: Option<Policy<B>>,
    optimizer: AgentOptimizer<B>,
    kind: OptimizerKind,
    /// Always the weights of `policy`: refreshed after every change; shared with the sampling
    /// threads.
    snapshot: Arc<PolicySnapshot>,
    /// The update's gradient, reused so that no update allocates or faults in 5 MB.
    gradient: PolicyGradient,
    learning_rate: f64,
    max_grad_norm: Option<f64>,
}

impl<B: AutodiffBackend> Agent<B> {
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
        let snapshot = policy.snapshot();
        Self {
            gradient: PolicyGradient::zeros_like(&snapshot),
            snapshot: Arc::new(snapshot),
            policy: Some(policy),
            optimizer: AgentOptimizer::new(kind),
            kind,
            learning_rate,
            max_grad_norm,
        }
    }

    pub fn policy(&self) -> &Policy<B> {
        self.policy
            .as_ref()
            .expect("the policy is back after each step")
    }

    /// The current weights, for sampling actions.
    pub fn snapshot(&self) -> &PolicySnapshot {
        &self.snapshot
    }

    /// The current weights, to share with other threads.
    pub fn shared_snapshot(&self) -> &Arc<PolicySnapshot> {
        &self.snapshot
    }

    /// The optimizer's state, as saved in checkpoints.
    pub fn optimizer_state(&self) -> anyhow::Result<Vec<u8>> {
        self.optimizer.state_bytes()
    }

    /// Replaces the policy and the optimizer's state with saved ones.
    pub fn restore(
        &mut self,
        policy: Policy<B>,
        optimizer_state: Vec<u8>,
        device: &B::Device,
    ) -> anyhow::Result<()> {
        let blank = std::mem::replace(&mut self.optimizer, AgentOptimizer::new(self.kind));
        self.optimizer = blank.with_state_bytes(optimizer_state, device)?;
        self.snapshot = Arc::new(policy.snapshot());
        self.policy = Some(policy);
        Ok(())
    }

    /// One optimizer step along the gradient that `gradient_of` writes, from the current
    /// weights into a zeroed buffer, while returning the losses it is of. A loss, gradient or
    /// resulting parameter that is not a finite number is an error: the step is not taken, or
    /// the agent must be dropped.
    pub fn step_with(
        &mut self,
        gradient_of: impl FnOnce(&PolicySnapshot, &mut PolicyGradient) -> Vec<f32>,
    ) -> Result<Vec<f32>, NotFinite> {
        let mut gradient = std::mem::take(&mut self.gradient);
        gradient.clear();
        let losses = gradient_of(&self.snapshot, &mut gradient);
        let result = self.step_along(&mut gradient, &losses);
        self.gradient = gradient;
        result.map(|()| losses)
    }

    /// One optimizer step along the gradients that `loss_and_gradient` computes with Burn's
    /// autodiff through the policy module, returning its losses; checked and clipped as
    /// [`Agent::step_with`] does the written gradient.
    pub fn step_autodiff(
        &mut self,
        loss_and_gradient: impl FnOnce(&Policy<B>) -> (Vec<f32>, GradientsParams),
    ) -> Result<Vec<f32>, NotFinite> {
        let (losses, mut gradients) = loss_and_gradient(self.policy());
        let policy = self
            .policy
            .take()
            .expect("the policy is back after each step");
        let norm = gradient_norm(&policy, &gradients);
        if losses.iter().any(|l| !l.is_finite()) || !norm.is_finite() {
            self.policy = Some(policy);
            return Err(NotFinite::Gradient {
                loss: losses.iter().sum(),
            });
        }
        if let Some(max) = self.max_grad_norm {
            if norm > max {
                scale_gradients(&policy, &mut gradients, (max / norm) as f32);
            }
        }
        let policy = self.optimizer.step(self.learning_rate, policy, gradients);
        self.snapshot = Arc::new(policy.snapshot());
        self.policy = Some(policy);
        if !self.snapshot.is_finite() {
            return Err(NotFinite::Parameters);
        }
        Ok(losses)
    }

    /// Checks and clips `gradient`, then takes the step.
    fn step_along(
        &mut self,
        gradient: &mut PolicyGradient,
        losses: &[f32],
    ) -> Result<(), NotFinite> {
        let norm = gradient.norm();
        if losses.iter().any(|l| !l.is_finite()) || !norm.is_finite() {
            return Err(NotFinite::Gradient {
                loss: losses.iter().sum(),
            });
        }
        if let Some(max) = self.max_grad_norm {
            if norm > max {
                gradient.scale((max / norm) as f32);
            }
        }
        self.apply(gradient);
        if !self.snapshot.is_finite() {
            return Err(NotFinite::Parameters);
        }
        Ok(())
    }

    /// One optimizer step along `gradient`.
    pub fn apply(&mut self, gradient: &PolicyGradient) {
        let policy = self
            .policy
            .take()
            .expect("the policy is back after each step");
        let params = gradient.to_params(&policy);
        let policy = self.optimizer.step(self.learning_rate, policy, params);
        self.snapshot = Arc::new(policy.snapshot());
        self.policy = Some(policy);
    }

    /// The current policy without autodiff, for evaluation and saving.
    pub fn inference_policy(&self) -> Policy<B::InnerBackend> {
        self.policy().valid()
    }
}

fn sum_of_squares<B: Backend, const D: usize>(tensor: Tensor<B, D>) -> f64 {
    (tensor.clone() * tensor).sum().into_scalar().elem::<f64>()
}

/// Sums the squares of the gradients of the parameters it visits.
struct GradientSquares<'a> {
    gradients: &'a GradientsParams,
    sum: f64,
}

impl<B: AutodiffBackend> ModuleVisitor<B> for GradientSquares<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        if let Some(g) = self.gradients.get::<B::InnerBackend, D>(param.id) {
            self.sum += sum_of_squares(g);
        }
    }
}

/// Multiplies the gradients of the parameters it visits by `factor`.
struct ScaleGradients<'a> {
    gradients: &'a mut GradientsParams,
    factor: f32,
}

impl<B: AutodiffBackend> ModuleVisitor<B> for ScaleGradients<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        if let Some(g) = self.gradients.remove::<B::InnerBackend, D>(param.id) {
            self.gradients.register(param.id, g.mul_scalar(self.factor));
        }
    }
}

/// Whether every parameter it visits is finite.
struct AllFinite(bool);

impl<B: Backend> ModuleVisitor<B> for AllFinite {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        // A NaN or an infinity anywhere makes the sum of magnitudes NaN or infinite.
        let total = param.val().abs().sum().into_scalar().elem::<f64>();
        self.0 &= total.is_finite();
    }
}

/// The L2 norm of `gradients` over every parameter of `module` (NaN or infinite if any value is).
fn gradient_norm<B: AutodiffBackend, M: AutodiffModule<B>>(
    module: &M,
    gradients: &GradientsParams,
) -> f64 {
    let mut squares = GradientSquares {
        gradients,
        sum: 0.0,
    };
    module.visit(&mut squares);
    squares.sum.sqrt()
}

/// Multiplies every gradient of `module`'s parameters by `factor`.
fn scale_gradients<B: AutodiffBackend, M: AutodiffModule<B>>(
    module: &M,
    gradients: &mut GradientsParams,
    factor: f32,
) {
    module.visit(&mut ScaleGradients { gradients, factor });
}

/// The policy and its value head being trained together (A2C, PPO), their optimizer, and
/// their weights. As [`Agent`], but the learning rate is given with each step (it is
/// annealed), the gradient is of both heads, and the optimizer steps the weights in place
/// ([`InPlaceOptimizer`], Burn's Adam or RMSProp done in one pass): these algorithms take many
/// steps per rollout, where Burn's own optimizer would cost several times the rollout on a
/// CPU. Burn modules are made from the weights to save and evaluate them.
///
/// Within an update the first-layer rows a step's gradient leaves at zero take that step
/// later ([`InPlaceOptimizer::step_deferred`]): when a minibatch's forward passes read them,
/// or at [`ActorCriticAgent::end_update`], which must come before the weights are read.
pub struct ActorCriticAgent<B: AutodiffBackend> {
    /// The weights, shared with the emulators' threads during a rollout.
    snapshot: Arc<ActorCriticSnapshot>,
    optimizer: InPlaceOptimizer,
    /// The step's gradient, reused.
    gradient: ActorCriticGradient,
    max_grad_norm: Option<f64>,
    /// Threads an optimizer step, and the gradient before it, are split over.
    threads: usize,
    device: B::Device,
}

impl<B: AutodiffBackend> ActorCriticAgent<B> {
    pub fn new(
        model: ActorCritic<B>,
        kind: OptimizerKind,
        max_grad_norm: Option<f64>,
        device: &B::Device,
    ) -> Self {
        let snapshot = model.snapshot();
        Self {
            gradient: ActorCriticGradient::zeros_like(&snapshot),
            optimizer: InPlaceOptimizer::new(in_place_rule(kind), &snapshot),
            snapshot: Arc::new(snapshot),
            max_grad_norm,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            device: device.clone(),
        }
    }

    /// The current network as a Burn module.
    pub fn model(&self) -> ActorCritic<B::InnerBackend> {
        self.shared_snapshot().to_module(&self.device)
    }

    /// Threads an optimizer step, and the gradient before it, are split over.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The current weights, to share with the emulators' threads.
    pub fn shared_snapshot(&self) -> &Arc<ActorCriticSnapshot> {
        assert!(
            self.optimizer.is_up_to_date(),
            "the weights are read only after end_update"
        );
        &self.snapshot
    }

    /// Saves the optimizer's state as `path`.
    pub fn save_optimizer(&self, path: &Path) -> anyhow::Result<()> {
        Ok(self.optimizer.save::<B::InnerBackend>(path, &self.device)?)
    }

    /// Brings every weight up to date after an update's steps, before the weights are read.
    pub fn end_update(&mut self) -> Result<(), NotFinite> {
        let weights = Arc::make_mut(&mut self.snapshot);
        if self.optimizer.catch_up(weights, self.threads) {
            Ok(())
        } else {
            Err(NotFinite::Parameters)
        }
    }

    /// Replaces the weights with `model`'s and the optimizer's state with the one saved at
    /// `optimizer`.
    pub fn restore(
        &mut self,
        model: ActorCritic<B::InnerBackend>,
        optimizer: &Path,
    ) -> anyhow::Result<()> {
        self.optimizer = self
            .optimizer
            .load::<B::InnerBackend>(optimizer, &self.device)?;
        self.snapshot = Arc::new(model.snapshot());
        Ok(())
    }

    /// One optimizer step with `learning_rate` along the gradient that `gradient_of` writes
    /// from the current weights into a zeroed buffer, returning what it returns (the loss
    /// terms, whose total loss is checked) and the gradient's norm before clipping. The global
    /// norm over both heads is clipped to `max_grad_norm`. A loss, gradient or resulting
    /// parameter that is not a finite number is an error. `reads` says which weights
    /// `gradient_of` reads.
    pub fn step_with<T>(
        &mut self,
        learning_rate: f64,
        reads: Reads,
        gradient_of: impl FnOnce(&ActorCriticSnapshot, &mut ActorCriticGradient) -> (f32, T),
    ) -> Result<(T, f64), NotFinite> {
        // The emulators have let go of the weights between rollouts, so this does not copy.
        let weights = Arc::make_mut(&mut self.snapshot);
        let read_finite = match reads {
            Reads::ActiveInputs(samples) => {
                let active = samples.iter().map(|s| s.active);
                self.optimizer
                    .catch_up_inputs(weights, active, self.threads)
            }
            Reads::Everything => self.optimizer.catch_up(weights, self.threads),
        };
        if !read_finite {
            return Err(NotFinite::Parameters);
        }
        let mut gradient = std::mem::take(&mut self.gradient);
        gradient.clear();
        let (loss, out) = gradient_of(&self.snapshot, &mut gradient);
        let norm = gradient.norm();
        let result = if !loss.is_finite() || !norm.is_finite() {
            Err(NotFinite::Gradient { loss })
        } else {
            let scale = match self.max_grad_norm {
                Some(max) if norm > max => (max / norm) as f32,
                _ => 1.0,
            };
            let weights = Arc::make_mut(&mut self.snapshot);
            if self
                .optimizer
                .step_deferred(learning_rate, weights, &gradient, scale, self.threads)
            {
                Ok(())
            } else {
                Err(NotFinite::Parameters)
            }
        };
        self.gradient = gradient;
        result.map(|()| (out, norm))
    }

    /// [`ActorCriticAgent::step_with`] with the gradient from Burn's autodiff: `loss_of` gives
    /// the loss of the network made from the current weights on the agent's backend (and what
    /// it returns besides), whose backward pass is the gradient, checked, clipped and stepped
    /// as the written-out one is.
    pub fn step_autodiff<T>(
        &mut self,
        learning_rate: f64,
        loss_of: impl FnOnce(&ActorCritic<B>) -> (Tensor<B, 1>, T),
    ) -> Result<(T, f64), NotFinite> {
        let device = self.device.clone();
        self.step_with(learning_rate, Reads::Everything, |snapshot, gradient| {
            let model = snapshot.to_module::<B>(&device);
            let (loss, out) = loss_of(&model);
            let value = loss.clone().into_scalar().elem::<f32>();
            gradient.add_autodiff(&model, &loss.backward());
            (value, out)
        })
    }

    /// The current policy without autodiff, for evaluation and saving.
    pub fn inference_policy(&self) -> Policy<B::InnerBackend> {
        self.model().policy
    }
}

/// The weights a step's gradient reads ([`ActorCriticAgent::step_with`]).
#[derive(Debug, Clone, Copy)]
pub enum Reads<'a> {
    /// The first-layer rows of these samples' active inputs, and every other parameter.
    ActiveInputs(&'a [PpoSample<'a>]),
    /// Every weight (a Burn module made from them).
    Everything,
}

/// The convolutional policy with its value head being trained (A2C, PPO; REINFORCE trains the
/// policy alone), and Burn's optimizer with its state: the gradient of each step is Burn's
/// autodiff through the network, on the backend, its global norm clipped to `max_grad_norm`.
pub struct ConvAgent<B: AutodiffBackend> {
    /// Always `Some` but during a step, which takes the network by value so that the backend
    /// may update the parameters it solely owns in place.
    network: Option<ConvPolicy<B>>,
    optimizer: AgentOptimizer<B, ConvPolicy<B>>,
    kind: OptimizerKind,
    max_grad_norm: Option<f64>,
}

impl<B: AutodiffBackend> ConvAgent<B> {
    pub fn new(network: ConvPolicy<B>, kind: OptimizerKind, max_grad_norm: Option<f64>) -> Self {
        Self {
            network: Some(network),
            optimizer: AgentOptimizer::new(kind),
            kind,
            max_grad_norm,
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

    /// The optimizer's state, as saved in checkpoints.
    pub fn optimizer_state(&self) -> anyhow::Result<Vec<u8>> {
        self.optimizer.state_bytes()
    }

    /// Replaces the network and the optimizer's state with saved ones.
    pub fn restore(
        &mut self,
        network: ConvPolicy<B>,
        optimizer_state: Vec<u8>,
        device: &B::Device,
    ) -> anyhow::Result<()> {
        let blank = std::mem::replace(&mut self.optimizer, AgentOptimizer::new(self.kind));
        self.optimizer = blank.with_state_bytes(optimizer_state, device)?;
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
        let (value, mut gradients, out) = gradients_of(&network);
        let norm = gradient_norm(&network, &gradients);
        if !value.is_finite() || !norm.is_finite() {
            self.network = Some(network);
            return Err(NotFinite::Gradient { loss: value });
        }
        if let Some(max) = self.max_grad_norm {
            if norm > max {
                scale_gradients(&network, &mut gradients, (max / norm) as f32);
            }
        }
        let network = self.optimizer.step(learning_rate, network, gradients);
        // Checked without autodiff: no graph is recorded for it.
        let mut finite = AllFinite(true);
        network.valid().visit(&mut finite);
        self.network = Some(network);
        if !finite.0 {
            return Err(NotFinite::Parameters);
        }
        Ok((out, norm))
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
