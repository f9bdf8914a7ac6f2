//! The agents being trained: a network, its optimizer with its state, and the guarded step
//! between them. An algorithm gives the gradient of its loss; the agent checks it, clips it
//! and takes the optimizer's step ([`StepGuard`], the same for every agent), and saves and
//! restores itself for checkpoints.
//!
//! - [`PolicyAgent`]: the paper's policy alone (REINFORCE), its gradient written out or Burn's.
//! - [`ActorCriticAgent`]: the policy with a value head (A2C, PPO), stepped in place.
//! - [`ConvAgent`]: the convolutional network with its value head, through Burn's autodiff
//!   and optimizer (every algorithm).

mod actor_critic;
mod conv;
mod policy;

use burn::module::{AutodiffModule, ModuleVisitor, Param};
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, AdamConfig, GradientsParams, Optimizer, RmsProp, RmsPropConfig};
use burn::prelude::*;
use burn::record::{FullPrecisionSettings, NamedMpkBytesRecorder, Recorder};
use burn::tensor::backend::AutodiffBackend;

pub use actor_critic::ActorCriticAgent;
pub use conv::ConvAgent;
pub use policy::PolicyAgent;

use crate::config::{OptimizerKind, ADAM_BETAS, ADAM_EPSILON, RMSPROP_DECAY, RMSPROP_EPSILON};

/// An update that produced a number that is not finite.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum NotFinite {
    #[error("the loss ({loss}) or its gradient is not a finite number")]
    Gradient { loss: f32 },
    #[error("a parameter of the policy became infinite or NaN after the update")]
    Parameters,
}

/// The guard around every optimizer step: no step along a loss or a gradient that is not a
/// finite number, a gradient whose global L2 norm is over `max_grad_norm` scaled down to it,
/// and an error where the step left a parameter that is not finite.
#[derive(Debug, Clone, Copy)]
struct StepGuard {
    max_grad_norm: Option<f64>,
}

impl StepGuard {
    /// Before the step: the factor to scale the gradient by (`None`: as it is), or why no step
    /// is taken.
    fn clip(&self, losses: &[f32], norm: f64) -> Result<Option<f32>, NotFinite> {
        if losses.iter().any(|l| !l.is_finite()) || !norm.is_finite() {
            return Err(NotFinite::Gradient {
                loss: losses.iter().sum(),
            });
        }
        Ok(self
            .max_grad_norm
            .filter(|&max| norm > max)
            .map(|max| (max / norm) as f32))
    }

    /// After the step: whether every parameter is still finite.
    fn check(finite: bool) -> Result<(), NotFinite> {
        if finite {
            Ok(())
        } else {
            Err(NotFinite::Parameters)
        }
    }
}

/// Burn's optimizer of an agent, with its state: of the policy alone, or of another module.
enum AgentOptimizer<B: AutodiffBackend, M: AutodiffModule<B>> {
    Adam(OptimizerAdaptor<Adam, M, B>),
    RmsProp(OptimizerAdaptor<RmsProp, M, B>),
}

fn state_recorder() -> NamedMpkBytesRecorder<FullPrecisionSettings> {
    NamedMpkBytesRecorder::new()
}

impl<B: AutodiffBackend, M: AutodiffModule<B>> AgentOptimizer<B, M> {
    fn new(kind: OptimizerKind) -> Self {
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

    /// Burn's step of `module` along `gradients`, guarded by `guard` (their norm checked and
    /// clipped); returns the module, stepped or not, and the norm before clipping.
    fn guarded_step(
        &mut self,
        guard: StepGuard,
        learning_rate: f64,
        module: M,
        losses: &[f32],
        mut gradients: GradientsParams,
    ) -> (M, Result<f64, NotFinite>) {
        let norm = gradient_norm(&module, &gradients);
        let factor = match guard.clip(losses, norm) {
            Ok(factor) => factor,
            Err(e) => return (module, Err(e)),
        };
        if let Some(factor) = factor {
            module.visit(&mut ScaleGradients {
                gradients: &mut gradients,
                factor,
            });
        }
        (self.step(learning_rate, module, gradients), Ok(norm))
    }

    /// Burn's step of `module` along `gradients`, unguarded.
    fn step(&mut self, learning_rate: f64, module: M, gradients: GradientsParams) -> M {
        match self {
            Self::Adam(o) => o.step(learning_rate, module, gradients),
            Self::RmsProp(o) => o.step(learning_rate, module, gradients),
        }
    }

    /// The optimizer's state as bytes (Burn's named MessagePack).
    fn state_bytes(&self) -> anyhow::Result<Vec<u8>> {
        let bytes = match self {
            Self::Adam(o) => state_recorder().record(o.to_record(), ()),
            Self::RmsProp(o) => state_recorder().record(o.to_record(), ()),
        };
        Ok(bytes?)
    }

    /// Replaces the state with the one `bytes` hold.
    fn restore(
        &mut self,
        kind: OptimizerKind,
        bytes: Vec<u8>,
        device: &B::Device,
    ) -> anyhow::Result<()> {
        *self = match std::mem::replace(self, Self::new(kind)) {
            Self::Adam(o) => Self::Adam(o.load_record(state_recorder().load(bytes, device)?)),
            Self::RmsProp(o) => Self::RmsProp(o.load_record(state_recorder().load(bytes, device)?)),
        };
        Ok(())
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

/// Whether every parameter of `module` is a finite number; read without autodiff, so that no
/// graph is recorded for it.
fn all_finite<B: AutodiffBackend, M: AutodiffModule<B>>(module: &M) -> bool {
    let mut finite = AllFinite(true);
    module.valid().visit(&mut finite);
    finite.0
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
