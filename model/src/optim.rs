//! Adam and RMSProp applied in place to an [`ActorCriticSnapshot`]'s weights, for A2C and
//! PPO, which step the optimizer many times per rollout (CleanRL: 4 epochs of 4 minibatches).
//!
//! Burn's optimizers step a module one tensor operation at a time, each a pass over the 1.28 M
//! first-layer weights that allocates a new tensor, and the weights must then be copied back
//! out for sampling: on the CPU that costs about 35 ms a step, several times the rollout it
//! follows. This is the same arithmetic as burn-optim 0.21's `Adam` and `RmsProp` (no weight
//! decay, no momentum, not centred), in one pass over each parameter split across the cores;
//! the tests hold it to Burn's to float rounding. Its state saves as a Burn record.

use std::path::Path;

use burn::module::{Module, Param, ParamId};
use burn::prelude::*;
use burn::record::Recorder;

use crate::actor_critic::{ActorCritic, ActorCriticGradient, ActorCriticSnapshot};
use crate::record::{read_record, recorder, write_atomically};
use crate::PolicyError;

/// The update rule and its constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InPlaceRule {
    Adam {
        beta_1: f32,
        beta_2: f32,
        epsilon: f32,
    },
    RmsProp {
        alpha: f32,
        epsilon: f32,
    },
}

/// An optimizer over a snapshot's weights, with its state.
#[derive(Debug, Clone, PartialEq)]
pub struct InPlaceOptimizer {
    rule: InPlaceRule,
    /// Adam's first moment, shaped as the weights (zeros, unused, for RMSProp).
    first: ActorCriticSnapshot,
    /// Adam's second moment, or RMSProp's running mean of squares.
    second: ActorCriticSnapshot,
    /// Steps taken: Adam's bias correction depends on it.
    steps: u64,
}

/// Parts longer than this are split across the threads.
const SPLIT_ABOVE: usize = 1 << 16;

impl InPlaceOptimizer {
    /// A fresh optimizer (zero moments) for weights shaped as `like`.
    pub fn new(rule: InPlaceRule, like: &ActorCriticSnapshot) -> Self {
        let mut zeros = like.clone();
        for part in zeros.parts_mut() {
            part.fill(0.0);
        }
        Self {
            rule,
            first: zeros.clone(),
            second: zeros,
            steps: 0,
        }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// One step with `learning_rate` along `gradient` times `scale` (1, or the factor that
    /// clips its norm), on `threads` threads. Returns whether every weight is still finite.
    pub fn step(
        &mut self,
        learning_rate: f64,
        weights: &mut ActorCriticSnapshot,
        gradient: &ActorCriticGradient,
        scale: f32,
        threads: usize,
    ) -> bool {
        self.steps += 1;
        let update = Update::new(self.rule, self.steps, learning_rate as f32, scale);
        let mut finite = true;
        let parts = weights
            .parts_mut()
            .into_iter()
            .zip(self.first.parts_mut())
            .zip(self.second.parts_mut())
            .zip(gradient.parts());
        for (((w, m), v), g) in parts {
            finite &= if w.len() > SPLIT_ABOVE && threads > 1 {
                let chunk = w.len().div_ceil(threads);
                std::thread::scope(|scope| {
                    let handles: Vec<_> = w
                        .chunks_mut(chunk)
                        .zip(m.chunks_mut(chunk))
                        .zip(v.chunks_mut(chunk))
                        .zip(g.chunks(chunk))
                        .map(|(((w, m), v), g)| scope.spawn(move || apply(update, w, m, v, g)))
                        .collect();
                    handles
                        .into_iter()
                        .all(|h| h.join().expect("an optimizer thread panicked"))
                })
            } else {
                apply(update, w, m, v, g)
            };
        }
        finite
    }

    /// Saves the state as `path` (a Burn record), written under a temporary name and renamed.
    pub fn save<B: Backend>(&self, path: &Path, device: &B::Device) -> Result<(), PolicyError> {
        let state = OptimizerState::<B> {
            first: self.first.to_module(device),
            second: self.second.to_module(device),
            steps: Param::initialized(
                ParamId::new(),
                Tensor::from_data(TensorData::new(vec![self.steps as i64], [1]), device),
            ),
        };
        let bytes = recorder()
            .record(state.into_record(), ())
            .map_err(|e| PolicyError::Write {
                path: path.to_path_buf(),
                source: std::io::Error::other(e.to_string()),
            })?;
        write_atomically(path, &bytes)
    }

    /// This optimizer with the state saved at `path`, refused if its moments are not shaped
    /// as this optimizer's.
    pub fn load<B: Backend>(&self, path: &Path, device: &B::Device) -> Result<Self, PolicyError> {
        let corrupt = |reason: String| PolicyError::Corrupt {
            path: path.to_path_buf(),
            reason,
        };
        let record = read_record(path, device)?;
        let blank = OptimizerState::<B> {
            first: self.first.to_module(device),
            second: self.second.to_module(device),
            steps: Param::initialized(ParamId::new(), Tensor::zeros([1], device)),
        };
        let state = blank.load_record(record);
        let steps: Vec<i64> = state
            .steps
            .val()
            .into_data()
            .convert::<i64>()
            .into_vec()
            .map_err(|e| corrupt(format!("{e:?}")))?;
        let loaded = Self {
            rule: self.rule,
            first: state.first.snapshot(),
            second: state.second.snapshot(),
            steps: steps.first().copied().unwrap_or(0).max(0) as u64,
        };
        let shapes = |o: &Self| o.first.shapes();
        if shapes(&loaded) != shapes(self) || loaded.second.shapes() != self.second.shapes() {
            return Err(PolicyError::SizeMismatch {
                path: path.to_path_buf(),
                expected: format!("optimizer moments of shapes {:?}", shapes(self)),
                found: format!("{:?}", shapes(&loaded)),
            });
        }
        Ok(loaded)
    }
}

/// What a saved optimizer holds: its moments as modules shaped as the network, and its steps.
#[derive(Module, Debug)]
struct OptimizerState<B: Backend> {
    first: ActorCritic<B>,
    second: ActorCritic<B>,
    steps: Param<Tensor<B, 1, Int>>,
}

/// `x`, or 0 where it is subnormal (below f32's smallest normal number).
///
/// The moments of a first-layer row whose inputs stay off decay by beta_1 (or beta_2) every
/// step, and after a few hundred steps fall into the subnormal range, where x86 CPUs compute
/// many times slower: with the frame beside its difference, a 30-minute PPO run spent most of
/// the optimizer's time there, and its frames/s halved. A moment that small moves no weight
/// (its step is below a weight's last bit), so this is Burn's rule wherever a step changes
/// anything; on normal numbers it is the same to the bit.
#[inline(always)]
fn normal_or_zero(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE {
        0.0
    } else {
        x
    }
}

/// One step's constants, in the form burn-optim 0.21 computes them (moments that become
/// subnormal are set to 0, [`normal_or_zero`]).
#[derive(Debug, Clone, Copy)]
enum Update {
    Adam {
        beta_1: f32,
        beta_2: f32,
        /// sqrt(1 - beta_2^t) / (1 - beta_1^t)
        factor: f32,
        /// epsilon sqrt(1 - beta_2^t)
        epsilon: f32,
        learning_rate: f32,
        scale: f32,
    },
    RmsProp {
        alpha: f32,
        epsilon: f32,
        learning_rate: f32,
        scale: f32,
    },
}

impl Update {
    fn new(rule: InPlaceRule, steps: u64, learning_rate: f32, scale: f32) -> Self {
        match rule {
            InPlaceRule::Adam {
                beta_1,
                beta_2,
                epsilon,
            } => {
                let time = steps.min(i32::MAX as u64) as i32;
                let correction_2 = (1.0 - beta_2.powi(time)).sqrt();
                Self::Adam {
                    beta_1,
                    beta_2,
                    factor: correction_2 / (1.0 - beta_1.powi(time)),
                    epsilon: epsilon * correction_2,
                    learning_rate,
                    scale,
                }
            }
            InPlaceRule::RmsProp { alpha, epsilon } => Self::RmsProp {
                alpha,
                epsilon,
                learning_rate,
                scale,
            },
        }
    }
}

/// Updates the weights `w` and moments `m`, `v` along the gradient `g` by `update`; returns
/// whether every new weight is finite. Compiled for AVX2 too, chosen at run time: this loop
/// bounds the optimizer, and twice as wide it takes about 0.6 of the time, to the same bits.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn apply(update: Update, w: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) -> bool {
    // A weight whose exponent bits are all set is infinite or NaN. The check runs inside
    // the loop (a pass fewer over memory, which bounds this loop) as an integer OR, which
    // vectorises where a float sum or an early exit would not.
    let not_finite = |w: f32| (w.to_bits() & 0x7f80_0000 == 0x7f80_0000) as u32;
    let mut bad = 0u32;
    match update {
        Update::Adam {
            beta_1,
            beta_2,
            factor,
            epsilon,
            learning_rate,
            scale,
        } => {
            for (((w, m), v), &g) in w.iter_mut().zip(m).zip(v).zip(g) {
                let g = g * scale;
                *m = normal_or_zero(*m * beta_1 + g * (1.0 - beta_1));
                *v = normal_or_zero(*v * beta_2 + g * g * (1.0 - beta_2));
                *w -= (*m * factor / (v.sqrt() + epsilon)) * learning_rate;
                bad |= not_finite(*w);
            }
        }
        Update::RmsProp {
            alpha,
            epsilon,
            learning_rate,
            scale,
        } => {
            for ((w, v), &g) in w.iter_mut().zip(v).zip(g) {
                let g = g * scale;
                *v = normal_or_zero(*v * alpha + g * g * (1.0 - alpha));
                *w -= (g / (v.sqrt() + epsilon)) * learning_rate;
                bad |= not_finite(*w);
            }
        }
    }
    bad == 0
}

#[cfg(test)]
mod tests;
