//! REINFORCE as the paper states it (Algorithm 1, one iteration): sample trajectories with the
//! current policy, compute their reward-to-go (Algorithm 2), subtract a baseline, and take one
//! optimizer step on L = sum_t -log pi(a_t | s_t) * (R_t - b): [`Reinforce`], one
//! [`iteration`] per update. The loop around it, with the run's bookkeeping, is
//! [`crate::train::train`]. The policy is the paper's network (its
//! gradient written out, or Burn's autodiff) or the convolutional one (Burn's autodiff), each
//! a [`ReinforceLearner`].

use std::sync::Arc;

use anyhow::{anyhow, Result};
use burn::module::AutodiffModule;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use burn::tensor::backend::AutodiffBackend;
use model::{ActiveInputs, ConvPolicy, ConvPolicyConfig, Policy, PolicyGradient, PolicyWeights};
use pong_env::{Environment, Observation};

use crate::agent::{ConvAgent, NotFinite, PolicyAgent};
use crate::algorithm::{Algorithm, Diverged, Episode, MakeEnv, Update, Updates};
use crate::checkpoint::{Checkpointed, Counters};
use crate::config::{Baseline, GradientPath, TrainingConfig};
use crate::conv::{self, ConvSampler};
use crate::play::{play_episode, EmulatorThreads, GamePolicy, Trajectory};

/// REINFORCE with `config`'s settings, for the run loop.
pub struct Reinforce<'a> {
    config: &'a TrainingConfig,
}

impl<'a> Reinforce<'a> {
    pub fn new(config: &'a TrainingConfig) -> Self {
        Self { config }
    }
}

impl<L: ReinforceLearner, E: Environment> Algorithm<L, E> for Reinforce<'_> {
    fn logs_updates(&self) -> bool {
        false
    }

    /// `trajectories_per_update` emulators: one on this thread, the others a thread each.
    fn start<'s, 'e: 's>(
        &'e self,
        scope: &'s std::thread::Scope<'s, 'e>,
        make_env: &'e MakeEnv<'e, E>,
        _counters: &Counters,
    ) -> Result<Box<dyn Updates<L> + 's>>
    where
        L: 's,
        E: 's,
    {
        let env = make_env()?;
        let seed = self.config.seed;
        let threads = EmulatorThreads::start(
            scope,
            self.config.trajectories_per_update - 1,
            move |_| make_env().map_err(|e| anyhow!("could not start an emulator: {e}")),
            move |env: &mut E, (episode, policy): EpisodeJob<L::Sampler>| {
                Ok(play_episode(seed, episode, env, policy.as_ref())?)
            },
        );
        Ok(Box::new(Iterations {
            config: self.config,
            env,
            threads,
        }))
    }
}

/// A sampling thread's job: play this episode of the run with this policy.
type EpisodeJob<P> = (u64, Arc<P>);

/// Started REINFORCE: its emulators.
struct Iterations<'a, L: ReinforceLearner, E> {
    config: &'a TrainingConfig,
    env: E,
    threads: EmulatorThreads<EpisodeJob<L::Sampler>, Trajectory>,
}

impl<L: ReinforceLearner, E: Environment> Updates<L> for Iterations<'_, L, E> {
    /// The next `trajectories_per_update` episodes of the run (fewer at its end), one step.
    fn update(&mut self, agent: &mut L, counters: &Counters) -> Result<Update> {
        let config = self.config;
        let first = counters.episodes;
        let n = (config.episodes - first).min(config.trajectories_per_update as u64) as usize;
        let played =
            iteration(config, &mut self.env, &self.threads, agent, first, n).map_err(|e| {
                match e.downcast::<NotFinite>() {
                    Ok(not_finite) => Diverged {
                        at: format!("episode {}", first + 1),
                        not_finite,
                    }
                    .into(),
                    Err(e) => e,
                }
            })?;
        let episodes = played
            .into_iter()
            .map(|(trajectory, loss)| Episode {
                steps: trajectory.len() as u64,
                total_reward: trajectory.total_reward(),
                info: trajectory.info,
                loss,
            })
            .collect();
        Ok(Update {
            episodes,
            ..Update::default()
        })
    }
}

/// What REINFORCE trains: a policy, the copy of it that samples the episodes, and the optimizer
/// that steps it.
pub trait ReinforceLearner: Checkpointed {
    /// What the sampling threads play episodes with.
    type Sampler: GamePolicy + Send + Sync + 'static;
    /// The current policy, for sampling.
    fn sampler(&self) -> Arc<Self::Sampler>;
    /// One optimizer step on the summed loss of `batch` (trajectories sampled with the current
    /// policy, each with its advantages), with `config`'s learning rate and gradient path;
    /// returns each trajectory's loss.
    fn update(
        &mut self,
        config: &TrainingConfig,
        batch: &[(&Trajectory, &[f32])],
    ) -> Result<Vec<f32>, NotFinite>;
}

/// The paper's network: its gradient written out, or by Burn's autodiff.
impl<B: AutodiffBackend> ReinforceLearner for PolicyAgent<B> {
    type Sampler = PolicyWeights;

    fn sampler(&self) -> Arc<PolicyWeights> {
        Arc::clone(self.shared_weights())
    }

    fn update(
        &mut self,
        config: &TrainingConfig,
        batch: &[(&Trajectory, &[f32])],
    ) -> Result<Vec<f32>, NotFinite> {
        match config.gradient {
            GradientPath::Written => update(self, batch),
            GradientPath::Autodiff => update_autodiff(self, batch),
        }
    }
}

/// The convolutional network: Burn's autodiff through it, [`AUTODIFF_CHUNK`] steps a pass. Its
/// value head has no part in this loss and keeps its initial weights.
impl<B: AutodiffBackend> ReinforceLearner for ConvAgent<B> {
    type Sampler = ConvSampler<B::InnerBackend>;

    fn sampler(&self) -> Arc<Self::Sampler> {
        Arc::new(ConvSampler::new(self.inference_network()))
    }

    fn update(
        &mut self,
        config: &TrainingConfig,
        batch: &[(&Trajectory, &[f32])],
    ) -> Result<Vec<f32>, NotFinite> {
        if batch.is_empty() {
            return Ok(Vec::new());
        }
        let sizes = self.network().config();
        let step = self.step_gradients(config.learning_rate, |network| {
            let mut gradients = GradientsAccumulator::new();
            let losses: Vec<f32> = batch
                .iter()
                .map(|(trajectory, advantages)| {
                    add_chunked_gradient(
                        network,
                        trajectory,
                        advantages,
                        &mut gradients,
                        |observations, actions, advantages| {
                            conv_policy_loss(network, &sizes, observations, actions, advantages)
                        },
                    )
                })
                .collect();
            (losses.iter().sum(), gradients.grads(), losses)
        });
        step.map(|(losses, _norm)| losses)
    }
}

/// One update from episodes `first..first + n` of the run: the first played on `env`, the
/// others on the sampling `threads`' emulators. The paper samples one trajectory per update; with
/// `n > 1` the update sums their losses (the gradient of n episodes; Adam's step size does not
/// grow with it). Returns each trajectory with its loss; a loss or parameter that is not a
/// finite number is a [`NotFinite`] error.
fn iteration<L: ReinforceLearner>(
    config: &TrainingConfig,
    env: &mut impl Environment,
    threads: &EmulatorThreads<EpisodeJob<L::Sampler>, Trajectory>,
    agent: &mut L,
    first: u64,
    n: usize,
) -> Result<Vec<(Trajectory, f32)>> {
    // Sample trajectories tau = (s_0, a_0, r_1, ..., s_T) with the current policy.
    let policy = agent.sampler();
    let others = (first + 1..first + n as u64).map(|episode| (episode, Arc::clone(&policy)));
    let (here, others) = threads.run_beside(others, || {
        play_episode(config.seed, first, env, policy.as_ref())
    })?;
    let trajectories: Vec<Trajectory> = std::iter::once(here?).chain(others).collect();
    drop(policy);
    // Reward-to-go R_t (Algorithm 2), minus the baseline b.
    let mut advantages: Vec<Vec<f32>> = trajectories
        .iter()
        .map(|t| advantages(&returns(config, &t.rewards), config.baseline))
        .collect();
    if config.normalize_advantages {
        normalize_batch(&mut advantages);
    }
    // L = sum_t -log pi(a_t | s_t) (R_t - b), summed over the trajectories; one step.
    let batch: Vec<(&Trajectory, &[f32])> = trajectories
        .iter()
        .zip(&advantages)
        .map(|(t, a)| (t, a.as_slice()))
        .collect();
    let losses = agent.update(config, &batch)?;
    Ok(trajectories.into_iter().zip(losses).collect())
}

/// The reward-to-go the config asks for.
fn returns(config: &TrainingConfig, rewards: &[f32]) -> Vec<f32> {
    let gamma = config.gamma as f32;
    if config.restart_return_at_point {
        reward_to_go_per_point(rewards, gamma)
    } else {
        reward_to_go(rewards, gamma)
    }
}

/// Normalises the advantages of all the update's steps together.
fn normalize_batch(advantages: &mut [Vec<f32>]) {
    let mut all: Vec<f32> = advantages.iter().flatten().copied().collect();
    normalize(&mut all);
    let mut values = all.into_iter();
    for a in advantages.iter_mut().flat_map(|a| a.iter_mut()) {
        *a = values.next().expect("same length");
    }
}

/// Algorithm 2: R_t = r_t + gamma * R_{t+1}, by one pass from the last step back.
pub fn reward_to_go(rewards: &[f32], gamma: f32) -> Vec<f32> {
    let mut returns = vec![0.0; rewards.len()];
    let mut running = 0.0;
    for t in (0..rewards.len()).rev() {
        running = rewards[t] + gamma * running;
        returns[t] = running;
    }
    returns
}

/// Reward-to-go that restarts at each point: R_t = r_t where r_t != 0 (a point was scored),
/// else r_t + gamma * R_{t+1}. In Pong a point ends a rally, so later points are no credit for
/// the actions of this one (Karpathy's pg-pong does the same).
pub fn reward_to_go_per_point(rewards: &[f32], gamma: f32) -> Vec<f32> {
    let mut returns = vec![0.0; rewards.len()];
    let mut running = 0.0;
    for t in (0..rewards.len()).rev() {
        if rewards[t] != 0.0 {
            running = 0.0;
        }
        running = rewards[t] + gamma * running;
        returns[t] = running;
    }
    returns
}

/// Scales `values` in place to zero mean and unit variance (only centres them when they are
/// all equal).
pub fn normalize(values: &mut [f32]) {
    if values.is_empty() {
        return;
    }
    let n = values.len() as f64;
    let mean = values.iter().map(|&v| v as f64).sum::<f64>() / n;
    let std = (values
        .iter()
        .map(|&v| (v as f64 - mean).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    for v in values.iter_mut() {
        let centred = *v as f64 - mean;
        *v = if std > 0.0 { centred / std } else { centred } as f32;
    }
}

/// R_t - b, with b = 0 or b = the mean of R_t over the trajectory.
pub fn advantages(returns: &[f32], baseline: Baseline) -> Vec<f32> {
    let b = match baseline {
        Baseline::None => 0.0,
        Baseline::Mean if returns.is_empty() => 0.0,
        Baseline::Mean => returns.iter().sum::<f32>() / returns.len() as f32,
    };
    returns.iter().map(|r| r - b).collect()
}

/// The loss L = sum_t -log pi(a_t | s_t) * advantage_t of a trajectory sampled with `policy`,
/// and its gradient, in one pass over the steps using the activations kept while sampling
/// (the update is on-policy: the parameters have not changed since).
pub fn loss_gradient(
    policy: &PolicyWeights,
    trajectory: &Trajectory,
    advantages: &[f32],
) -> (f32, PolicyGradient) {
    let mut gradient = PolicyGradient::zeros_like(policy);
    let loss = add_loss_gradient(policy, trajectory, advantages, &mut gradient);
    (loss, gradient)
}

/// [`loss_gradient`] added into `gradient` (the gradients of a sum of losses add up), without
/// allocating; returns the loss.
pub fn add_loss_gradient(
    policy: &PolicyWeights,
    trajectory: &Trajectory,
    advantages: &[f32],
    gradient: &mut PolicyGradient,
) -> f32 {
    let (h, a) = (policy.hidden_size(), policy.num_actions());
    assert_eq!(
        trajectory.hidden.len(),
        trajectory.len() * h,
        "activations were not kept"
    );
    let mut loss = 0.0;
    let steps = trajectory
        .observations
        .iter()
        .zip(trajectory.hidden.chunks_exact(h))
        .zip(trajectory.probabilities.chunks_exact(a))
        .zip(trajectory.actions.iter().zip(advantages));
    for (((s, hidden), probabilities), (&action, &advantage)) in steps {
        loss += policy.accumulate_gradient(
            gradient,
            s.active(),
            hidden,
            probabilities,
            action,
            advantage,
        );
    }
    loss
}
/// One optimizer step on the summed loss of several trajectories (sampled with the agent's
/// current policy), each with its advantages; returns each trajectory's loss.
pub fn update<B: AutodiffBackend>(
    agent: &mut PolicyAgent<B>,
    batch: &[(&Trajectory, &[f32])],
) -> Result<Vec<f32>, NotFinite> {
    if batch.is_empty() {
        return Ok(Vec::new());
    }
    agent.step_with(|policy, gradient| {
        batch
            .iter()
            .map(|(trajectory, advantages)| {
                add_loss_gradient(policy, trajectory, advantages, gradient)
            })
            .collect()
    })
}

/// Steps per forward and backward pass of the autodiff path. The loss is a sum over steps, so
/// the gradients of consecutive chunks add up to the whole trajectory's, and a chunk bounds
/// what the backend holds for the backward pass.
pub const AUTODIFF_CHUNK: usize = 512;

/// The paper's loss over some steps through Burn's forward of the policy module (its sparse
/// form, the rows of the active inputs): sum_t -log pi(a_t | s_t) * advantage_t.
pub fn policy_loss<B: Backend>(
    policy: &Policy<B>,
    observations: &[Observation],
    actions: &[usize],
    advantages: &[f32],
) -> Tensor<B, 1> {
    let device = policy.hidden.weight.device();
    let batch = ActiveInputs::new(observations.iter().map(Observation::active), &device);
    weighted_log_probability_loss(policy.log_probabilities_sparse(&batch), actions, advantages)
}

/// The same loss through the convolutional network, on its pixels.
pub fn conv_policy_loss<B: Backend>(
    network: &ConvPolicy<B>,
    sizes: &ConvPolicyConfig,
    observations: &[Observation],
    actions: &[usize],
    advantages: &[f32],
) -> Tensor<B, 1> {
    let pixels = conv::pixels(sizes, observations, &network.hidden.weight.device());
    weighted_log_probability_loss(log_softmax(network.logits(pixels), 1), actions, advantages)
}

/// sum_t -log_probabilities[t, a_t] * advantage_t, from `[steps, actions]` log-probabilities.
fn weighted_log_probability_loss<B: Backend>(
    log_probabilities: Tensor<B, 2>,
    actions: &[usize],
    advantages: &[f32],
) -> Tensor<B, 1> {
    let device = log_probabilities.device();
    let n = actions.len();
    let actions: Vec<i64> = actions.iter().map(|&a| a as i64).collect();
    let actions = Tensor::<B, 2, Int>::from_data(TensorData::new(actions, [n, 1]), &device);
    let advantages =
        Tensor::<B, 2>::from_data(TensorData::new(advantages.to_vec(), [n, 1]), &device);
    (log_probabilities.gather(1, actions) * advantages)
        .sum()
        .neg()
}

/// The loss of `trajectory` and its gradient by Burn's autodiff on the policy's backend,
/// [`AUTODIFF_CHUNK`] steps at a time, added into `gradients`; returns the loss.
pub fn add_autodiff_loss_gradient<B: AutodiffBackend>(
    policy: &Policy<B>,
    trajectory: &Trajectory,
    advantages: &[f32],
    gradients: &mut GradientsAccumulator<Policy<B>>,
) -> f32 {
    add_chunked_gradient(
        policy,
        trajectory,
        advantages,
        gradients,
        |observations, actions, advantages| policy_loss(policy, observations, actions, advantages),
    )
}

/// The loss of `trajectory` through `loss_of` (the loss of some consecutive steps, through
/// `module`), differentiated by Burn's autodiff [`AUTODIFF_CHUNK`] steps at a time and added
/// into `gradients`; returns the loss.
fn add_chunked_gradient<B: AutodiffBackend, M: AutodiffModule<B>>(
    module: &M,
    trajectory: &Trajectory,
    advantages: &[f32],
    gradients: &mut GradientsAccumulator<M>,
    loss_of: impl Fn(&[Observation], &[usize], &[f32]) -> Tensor<B, 1>,
) -> f32 {
    let mut loss = 0.0;
    for start in (0..trajectory.len()).step_by(AUTODIFF_CHUNK) {
        let end = (start + AUTODIFF_CHUNK).min(trajectory.len());
        let chunk = loss_of(
            &trajectory.observations[start..end],
            &trajectory.actions[start..end],
            &advantages[start..end],
        );
        loss += chunk.clone().into_scalar().elem::<f32>();
        gradients.accumulate(
            module,
            GradientsParams::from_grads(chunk.backward(), module),
        );
    }
    loss
}

/// [`update`] with the gradient from Burn's autodiff through the policy module instead of the
/// written-out one: the same step to float rounding, on whatever backend the agent is on.
pub fn update_autodiff<B: AutodiffBackend>(
    agent: &mut PolicyAgent<B>,
    batch: &[(&Trajectory, &[f32])],
) -> Result<Vec<f32>, NotFinite> {
    if batch.is_empty() {
        return Ok(Vec::new());
    }
    agent.step_autodiff(|policy| {
        let mut gradients = GradientsAccumulator::new();
        let losses = batch
            .iter()
            .map(|(trajectory, advantages)| {
                add_autodiff_loss_gradient(policy, trajectory, advantages, &mut gradients)
            })
            .collect();
        (losses, gradients.grads())
    })
}

#[cfg(test)]
mod tests;
