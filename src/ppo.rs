//! A2C and PPO (Schulman et al. 2017) on the sparse path, read top to bottom as CleanRL's
//! `ppo_atari.py`: for each update, a rollout of `rollout_steps` steps on each of `num_envs`
//! emulators with the current policy; advantages by GAE(gamma, lambda), bootstrapped from the
//! learned value V where a rollout or a step cap cuts an episode and never at a game's end;
//! then `update_epochs` passes over the rollout in `minibatches` shuffled minibatches, one
//! optimizer step each on the clipped surrogate, the (clipped) value loss and the entropy
//! bonus, advantages normalised per minibatch, the global gradient norm clipped, the learning
//! rate annealed linearly over the run, and the epochs ended early past a KL target. A2C is
//! the same loop with one epoch, one minibatch and no clipping.
//!
//! As in REINFORCE, the policy's first layer touches only the active inputs and the gradient
//! is written out ([`model::ActorCriticWeights::accumulate_ppo_gradient`]), or Burn's
//! autodiff differentiates the same loss ([`model::ppo_loss`]). The convolutional network
//! (`network = "conv"`) trains through the same loop on pixels, its gradient Burn's and its
//! rollouts sampled from a copy of it on the backend ([`Learner`]). The run's
//! bookkeeping is REINFORCE's: `metrics.csv` a row per episode (written after the update that
//! follows its end, with that update's loss), plus `updates.csv` a row per update; checkpoints
//! hold both heads, the optimizer's state and where each emulator is in its episode, so that a
//! resumed run goes on exactly as an uninterrupted one.

pub mod conv;
mod emulators;

use anyhow::Result;
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::Tensor;
use model::{
    ppo_loss, ActiveInputs, ActorCritic, ActorCriticGradient, ActorCriticWeights, PpoLoss,
    PpoSample, PpoTargets, PpoTerms,
};
use pong_env::{Environment, Observation};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub use emulators::{Emulators, Finished, Segment};

use crate::agent::{ActorCriticAgent, NotFinite};
use crate::algorithm::{self, Diverged, MakeEnv, Update, Updates};
use crate::checkpoint::{Checkpointed, Counters};
use crate::config::{Algorithm, GradientPath, TrainingConfig};
use crate::gae;
use crate::metrics::UpdateRecord;
use crate::play::{episode_seeds, ActorCriticPolicy};

/// What A2C and PPO train: a policy with a value head and the optimizer that steps it.
pub trait Learner: Checkpointed {
    /// What the emulators' threads play a rollout with.
    type Rollout: ActorCriticPolicy;
    /// The current policy, for a rollout.
    fn rollout_policy(&self) -> Self::Rollout;
    /// One optimizer step with `learning_rate` on the mean `loss` over a minibatch, its
    /// gradient computed as `gradient` says; returns the loss terms' means and the gradient's
    /// norm before clipping.
    fn step(
        &mut self,
        learning_rate: f64,
        minibatch: &Minibatch,
        loss: &PpoLoss,
        gradient: GradientPath,
    ) -> Result<(PpoTerms, f64), NotFinite>;
    /// An update's optimizer steps: `steps` calls [`Learner::step`] for each minibatch; the
    /// weights are read (for the next rollout, an evaluation, a checkpoint) only after.
    fn update<T>(
        &mut self,
        steps: impl FnOnce(&mut Self) -> Result<T, NotFinite>,
    ) -> Result<T, NotFinite> {
        steps(self)
    }
}

/// The network on sparse inputs: its gradient written out or by Burn's autodiff.
impl<B: AutodiffBackend> Learner for ActorCriticAgent<B> {
    type Rollout = std::sync::Arc<ActorCriticWeights>;

    fn rollout_policy(&self) -> Self::Rollout {
        self.shared_weights().clone()
    }

    fn step(
        &mut self,
        learning_rate: f64,
        minibatch: &Minibatch,
        loss: &PpoLoss,
        gradient: GradientPath,
    ) -> Result<(PpoTerms, f64), NotFinite> {
        let samples = &minibatch.samples;
        match gradient {
            GradientPath::Written => {
                let threads = self.threads();
                self.step_on(learning_rate, samples, |weights, g| {
                    let terms = minibatch_gradient(weights, samples, loss, g, threads);
                    (terms.loss, terms)
                })
            }
            GradientPath::Autodiff => {
                self.step_autodiff(learning_rate, |model| minibatch_loss(model, samples, loss))
            }
        }
    }

    fn update<T>(
        &mut self,
        steps: impl FnOnce(&mut Self) -> Result<T, NotFinite>,
    ) -> Result<T, NotFinite> {
        ActorCriticAgent::update(self, steps)
    }
}

/// A2C or PPO with `config`'s settings, for the run loop.
pub struct Ppo<'a> {
    config: &'a TrainingConfig,
}

impl<'a> Ppo<'a> {
    pub fn new(config: &'a TrainingConfig) -> Self {
        Self { config }
    }
}

impl<L: Learner, E: Environment> algorithm::Algorithm<L, E> for Ppo<'_> {
    fn logs_updates(&self) -> bool {
        true
    }

    /// `num_envs` emulators over every core, each going on from where `counters` leaves it.
    fn start<'s, 'e: 's>(
        &'e self,
        scope: &'s std::thread::Scope<'s, 'e>,
        make_env: &'e MakeEnv<'e, E>,
        counters: &Counters,
    ) -> Result<Box<dyn Updates<L> + 's>>
    where
        L: 's,
        E: 's,
    {
        let config = self.config;
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(config.num_envs);
        let emulators = Emulators::start(
            scope,
            make_env,
            config.seed,
            config.num_envs,
            threads,
            &counters.emulators,
        );
        let (epochs, minibatches) = match config.algorithm {
            Algorithm::Ppo => (config.update_epochs, config.minibatches),
            _ => (1, 1),
        };
        Ok(Box::new(Rollouts {
            config,
            emulators,
            loss: loss_of(config),
            epochs,
            minibatches,
        }))
    }
}

/// Started A2C or PPO: its emulators and its loss.
struct Rollouts<'a, L: Learner> {
    config: &'a TrainingConfig,
    emulators: Emulators<L::Rollout>,
    loss: PpoLoss,
    epochs: usize,
    minibatches: usize,
}

impl<L: Learner> Updates<L> for Rollouts<'_, L> {
    /// A rollout on every emulator, its advantages, then the epochs of minibatch steps.
    fn update(&mut self, agent: &mut L, counters: &Counters) -> Result<Update> {
        let (config, loss) = (self.config, &mut self.loss);
        let update = counters.updates + 1;
        let diverged = |not_finite| Diverged {
            at: format!("update {update}"),
            not_finite,
        };
        // Anneal the learning rate (and the entropy bonus, if asked) linearly to 0 over the
        // run.
        let remaining = 1.0 - fraction_done(config, counters);
        let learning_rate = config.learning_rate * if config.anneal_lr { remaining } else { 1.0 };
        loss.entropy_coefficient = entropy_coefficient(config, remaining);

        // The rollout: T steps on each of the N emulators with the current policy, its
        // log-probabilities and values kept.
        let rollout = self
            .emulators
            .rollout(&agent.rollout_policy(), config.rollout_steps)?;

        // Advantages by GAE and the value targets, returns = A + V.
        let batch = Batch::new(&rollout, config.gamma as f32, config.gae_lambda as f32);
        let explained = explained_variance(&batch.values, &batch.returns);

        // K epochs over the rollout in M shuffled minibatches, a step each.
        let mut order: Vec<usize> = (0..batch.len()).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(shuffle_seed(config.seed, update));
        let mut last = PpoTerms::default();
        let (mut clipped, mut steps, mut epochs_done, mut grad_norm) = (0.0, 0, 0, 0.0);
        let (epochs, minibatches) = (self.epochs, self.minibatches);
        agent
            .update(|agent| {
                for _ in 0..epochs {
                    order.shuffle(&mut rng);
                    for m in 0..minibatches {
                        let indices = minibatch(&order, m, minibatches);
                        let minibatch = batch.minibatch(indices, config.normalize_advantages);
                        let (terms, norm) =
                            agent.step(learning_rate, &minibatch, loss, config.gradient)?;
                        last = terms;
                        clipped += terms.clipped as f64;
                        steps += 1;
                        grad_norm = norm;
                    }
                    epochs_done += 1;
                    // End the epochs early once the policy has moved past the KL target.
                    if let Some(target) = config.target_kl.filter(|_| loss.clip.is_some()) {
                        if last.approx_kl as f64 > target {
                            break;
                        }
                    }
                }
                Ok(())
            })
            .map_err(diverged)?;

        // The episodes that ended in the rollout (by step, then emulator), and the update.
        Ok(Update {
            episodes: ended_in_order(&rollout)
                .into_iter()
                .map(|finished| finished.episode(last.loss))
                .collect(),
            record: Some(UpdateRecord {
                learning_rate,
                policy_loss: last.policy_loss,
                value_loss: last.value_loss,
                entropy: last.entropy,
                approx_kl: last.approx_kl,
                clip_fraction: (clipped / steps.max(1) as f64) as f32,
                explained_variance: explained,
                epochs: epochs_done,
                grad_norm,
                // The run loop's counters.
                ..UpdateRecord::default()
            }),
            emulators: Some(rollout.iter().map(|s| s.state.clone()).collect()),
        })
    }
}

/// The loss the algorithm minimises: PPO's clipped one, or A2C's without clipping.
fn loss_of(config: &TrainingConfig) -> PpoLoss {
    let ppo = config.algorithm == Algorithm::Ppo;
    let clip = config.clip_coef as f32;
    PpoLoss {
        clip: ppo.then_some(clip),
        value_clip: (ppo && config.clip_value_loss).then_some(clip),
        value_coefficient: config.value_coef as f32,
        entropy_coefficient: config.entropy_coef as f32,
    }
}

/// The entropy bonus's coefficient with `remaining` of the run to play: `entropy_coef`, or
/// that share of it with `anneal_entropy`. Late in a run most states' actions no longer change
/// the score, and a constant bonus pushes them back towards uniform, which costs sampled games
/// points.
fn entropy_coefficient(config: &TrainingConfig, remaining: f64) -> f32 {
    let share = if config.anneal_entropy {
        remaining
    } else {
        1.0
    };
    (config.entropy_coef * share) as f32
}

/// The fraction of the run played, by `episodes` or by `max_frames`, whichever is further.
fn fraction_done(config: &TrainingConfig, counters: &Counters) -> f64 {
    let by_episodes = counters.episodes as f64 / config.episodes as f64;
    let by_frames = config
        .max_frames
        .map_or(0.0, |frames| counters.total_frames as f64 / frames as f64);
    by_episodes.max(by_frames).clamp(0.0, 1.0)
}

/// The seed of update `update`'s minibatch shuffles: a resumed run draws the same ones.
fn shuffle_seed(seed: u64, update: u64) -> u64 {
    const SHUFFLES: u64 = 0x7368_7566_666c_6573;
    episode_seeds(seed ^ SHUFFLES, update).0
}

/// Minibatch `m` of `count` of the shuffled `order`: consecutive slices whose sizes differ by
/// at most one.
fn minibatch(order: &[usize], m: usize, count: usize) -> &[usize] {
    let n = order.len();
    &order[m * n / count..(m + 1) * n / count]
}

/// The rollout's steps, emulator after emulator, with their advantages and value targets.
#[derive(Debug, Default)]
struct Batch<'a> {
    observations: Vec<&'a Observation>,
    actions: Vec<usize>,
    log_probabilities: Vec<f32>,
    values: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
}

impl<'a> Batch<'a> {
    fn new(rollout: &'a [Segment], gamma: f32, lambda: f32) -> Self {
        let mut batch = Self::default();
        for s in rollout {
            let advantages =
                gae::advantages(&s.rewards, &s.values, &s.nexts, s.bootstrap, gamma, lambda);
            batch.returns.extend(gae::returns(&advantages, &s.values));
            batch.advantages.extend(advantages);
            batch.observations.extend(s.observations.iter());
            batch.actions.extend(&s.actions);
            batch.log_probabilities.extend(&s.log_probabilities);
            batch.values.extend(&s.values);
        }
        batch
    }

    fn len(&self) -> usize {
        self.actions.len()
    }
}

/// The steps of a minibatch: their observations, and what the loss takes of each.
pub struct Minibatch<'a> {
    pub observations: Vec<&'a Observation>,
    pub samples: Vec<PpoSample<'a>>,
}

impl Batch<'_> {
    /// The steps `indices` of the batch, as [`Batch::samples`] gives them.
    fn minibatch(&self, indices: &[usize], normalize: bool) -> Minibatch<'_> {
        Minibatch {
            observations: indices.iter().map(|&i| self.observations[i]).collect(),
            samples: self.samples(indices, normalize),
        }
    }

    /// The steps `indices` of the batch as the loss sees them. With `normalize`, their
    /// advantages are scaled to zero mean and unit (sample) standard deviation first.
    fn samples(&self, indices: &[usize], normalize: bool) -> Vec<PpoSample<'_>> {
        let mut advantages: Vec<f32> = indices.iter().map(|&i| self.advantages[i]).collect();
        if normalize {
            normalize_minibatch(&mut advantages);
        }
        indices
            .iter()
            .zip(advantages)
            .map(|(&i, advantage)| PpoSample {
                active: self.observations[i].active(),
                action: self.actions[i],
                old_log_probability: self.log_probabilities[i],
                old_value: self.values[i],
                advantage,
                target: self.returns[i],
            })
            .collect()
    }
}

/// The gradient of the mean loss over a minibatch into `gradient`, written out at the current
/// weights; returns the loss terms' means.
fn minibatch_gradient(
    weights: &ActorCriticWeights,
    samples: &[PpoSample],
    loss: &PpoLoss,
    gradient: &mut ActorCriticGradient,
    threads: usize,
) -> PpoTerms {
    let weight = 1.0 / samples.len() as f32;
    weights.accumulate_ppo_minibatch(gradient, samples, loss, weight, threads)
}

/// The mean loss over a minibatch through Burn's forward of `model` on its backend (the
/// sparse form: the rows of the active inputs), to differentiate; with the terms' means.
fn minibatch_loss<B: Backend>(
    model: &ActorCritic<B>,
    samples: &[PpoSample],
    loss: &PpoLoss,
) -> (Tensor<B, 1>, PpoTerms) {
    let device = model.policy.hidden.weight.device();
    let observations = ActiveInputs::new(samples.iter().map(|s| s.active), &device);
    let (logits, values) = model.forward_sparse(&observations);
    ppo_loss(logits, values, &PpoTargets::new(samples, &device), loss)
}

/// (A - mean) / (std + 1e-8), std the sample standard deviation (CleanRL's, through
/// `torch.std`); a minibatch of one is only centred.
pub fn normalize_minibatch(advantages: &mut [f32]) {
    let n = advantages.len();
    if n == 0 {
        return;
    }
    let mean = advantages.iter().map(|&a| a as f64).sum::<f64>() / n as f64;
    let variance = if n > 1 {
        advantages
            .iter()
            .map(|&a| (a as f64 - mean).powi(2))
            .sum::<f64>()
            / (n - 1) as f64
    } else {
        0.0
    };
    let std = variance.sqrt();
    for a in advantages.iter_mut() {
        *a = ((*a as f64 - mean) / (std + 1e-8)) as f32;
    }
}

/// 1 - Var(returns - values) / Var(returns): how much of the returns' variance the value
/// explains; NaN when the returns do not vary.
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f32 {
    fn variance(xs: &[f64]) -> f64 {
        if xs.is_empty() {
            return 0.0;
        }
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64
    }
    let y: Vec<f64> = returns.iter().map(|&r| r as f64).collect();
    let residual: Vec<f64> = returns
        .iter()
        .zip(values)
        .map(|(&r, &v)| r as f64 - v as f64)
        .collect();
    let var_y = variance(&y);
    if var_y == 0.0 {
        return f32::NAN;
    }
    (1.0 - variance(&residual) / var_y) as f32
}

/// The episodes that ended in the rollout, by the step they ended at, then by emulator: the
/// order their rows take in `metrics.csv`, whatever threads played them.
fn ended_in_order(rollout: &[Segment]) -> Vec<&Finished> {
    let mut ended: Vec<(usize, usize, &Finished)> = rollout
        .iter()
        .enumerate()
        .flat_map(|(k, s)| s.finished.iter().map(move |f| (f.step, k, f)))
        .collect();
    ended.sort_by_key(|&(step, k, _)| (step, k));
    ended.into_iter().map(|(_, _, f)| f).collect()
}

#[cfg(test)]
mod tests;
