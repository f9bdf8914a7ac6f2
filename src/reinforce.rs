//! REINFORCE as the paper states it: sample a trajectory from the policy, compute the
//! reward-to-go (Algorithm 2), subtract a baseline, and take one Adam step on
//! L = sum_t -log pi(a_t | s_t) * (R_t - b). The loop that strings these together is
//! [`crate::train::train`].

use burn::module::AutodiffModule;
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, AdamConfig, GradientsAccumulator, GradientsParams, Optimizer};
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;
use model::{ActiveInputs, Policy, PolicySnapshot, Scratch};
use pong_env::{EnvError, Environment, Info};
use rand::Rng;

use crate::config::{Baseline, ADAM_BETAS, ADAM_EPSILON};

/// One episode played by the policy: what the update needs, and how it ended.
#[derive(Debug, Clone, Default)]
pub struct Trajectory {
    /// s_t as active inputs, for t = 0..T.
    pub observations: Vec<Vec<u32>>,
    /// a_t, indices into the action set.
    pub actions: Vec<usize>,
    /// r_{t+1}, the reward that followed a_t.
    pub rewards: Vec<f32>,
    /// The environment's info after the last step.
    pub info: Info,
    /// The game ended (rather than being cut off).
    pub terminated: bool,
}

impl Trajectory {
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    pub fn total_reward(&self) -> f32 {
        self.rewards.iter().sum()
    }
}

/// How an action is chosen from the policy's probabilities.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionChoice {
    /// Sampled from the distribution, as in training and the paper's evaluation.
    Sample,
    /// The most likely action.
    Greedy,
}

/// Picks an action from `probabilities`.
pub fn choose_action(probabilities: &[f32], choice: ActionChoice, rng: &mut impl Rng) -> usize {
    match choice {
        ActionChoice::Greedy => {
            probabilities
                .iter()
                .enumerate()
                .fold(
                    (0, f32::MIN),
                    |best, (a, &p)| if p > best.1 { (a, p) } else { best },
                )
                .0
        }
        ActionChoice::Sample => {
            let u: f32 = rng.random();
            let mut cumulative = 0.0;
            for (a, &p) in probabilities.iter().enumerate() {
                cumulative += p;
                if u < cumulative {
                    return a;
                }
            }
            probabilities.len() - 1
        }
    }
}

/// Plays one episode from a reset (re-seeded with `env_seed` when given) until the game ends
/// or the environment cuts it off, choosing each action from `policy`.
pub fn sample_trajectory(
    env: &mut impl Environment,
    policy: &PolicySnapshot,
    choice: ActionChoice,
    rng: &mut impl Rng,
    env_seed: Option<u64>,
) -> Result<Trajectory, EnvError> {
    let (mut observation, _) = env.reset(env_seed)?;
    let mut trajectory = Trajectory::default();
    let mut scratch = Scratch::default();
    let mut probabilities = vec![0.0; policy.num_actions()];
    loop {
        policy.probabilities_into(observation.active(), &mut scratch, &mut probabilities);
        let action = choose_action(&probabilities, choice, rng);
        let step = env.step(action)?;
        trajectory.observations.push(observation.active().to_vec());
        trajectory.actions.push(action);
        trajectory.rewards.push(step.reward);
        if step.done() {
            trajectory.terminated = step.terminated;
            trajectory.info = step.info;
            return Ok(trajectory);
        }
        observation = step.observation;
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

/// R_t - b, with b = 0 or b = the mean of R_t over the trajectory.
pub fn advantages(returns: &[f32], baseline: Baseline) -> Vec<f32> {
    let b = match baseline {
        Baseline::None => 0.0,
        Baseline::Mean if returns.is_empty() => 0.0,
        Baseline::Mean => returns.iter().sum::<f32>() / returns.len() as f32,
    };
    returns.iter().map(|r| r - b).collect()
}

/// Steps per forward/backward pass of the update. The loss is a sum over steps, so the
/// gradients of consecutive chunks add up to that of the whole trajectory, while memory stays
/// bounded for any episode length.
const UPDATE_CHUNK: usize = 512;

/// The paper's loss over a slice of a trajectory: sum_t -log pi(a_t | s_t) * advantage_t.
pub fn policy_loss<B: Backend>(
    policy: &Policy<B>,
    observations: &[Vec<u32>],
    actions: &[usize],
    advantages: &[f32],
) -> Tensor<B, 1> {
    let device = policy.hidden.weight.device();
    let n = actions.len();
    let batch = ActiveInputs::new(observations.iter().map(Vec::as_slice), &device);
    let actions: Vec<i64> = actions.iter().map(|&a| a as i64).collect();
    let actions = Tensor::<B, 2, Int>::from_data(TensorData::new(actions, [n, 1]), &device);
    let advantages =
        Tensor::<B, 2>::from_data(TensorData::new(advantages.to_vec(), [n, 1]), &device);
    let log_probs = policy.log_probabilities_sparse(&batch).gather(1, actions);
    (log_probs * advantages).sum().neg()
}

/// The policy being trained and its optimizer.
pub struct Agent<B: AutodiffBackend> {
    pub policy: Policy<B>,
    pub optimizer: OptimizerAdaptor<Adam, Policy<B>, B>,
    learning_rate: f64,
}

impl<B: AutodiffBackend> Agent<B> {
    pub fn new(policy: Policy<B>, learning_rate: f64) -> Self {
        Self {
            policy,
            optimizer: Self::adam(),
            learning_rate,
        }
    }

    /// Replaces the policy and Adam's state with saved ones.
    pub fn restore(
        &mut self,
        policy: Policy<B>,
        optimizer: <OptimizerAdaptor<Adam, Policy<B>, B> as Optimizer<Policy<B>, B>>::Record,
    ) {
        self.policy = policy;
        let blank = Self::adam();
        self.optimizer = std::mem::replace(&mut self.optimizer, blank).load_record(optimizer);
    }

    fn adam() -> OptimizerAdaptor<Adam, Policy<B>, B> {
        AdamConfig::new()
            .with_beta_1(ADAM_BETAS.0)
            .with_beta_2(ADAM_BETAS.1)
            .with_epsilon(ADAM_EPSILON)
            .init()
    }

    /// One Adam step on the loss of `trajectory` weighted by `advantages`; returns the loss.
    pub fn update(&mut self, trajectory: &Trajectory, advantages: &[f32]) -> f32 {
        let mut accumulated = GradientsAccumulator::<Policy<B>>::new();
        let mut loss = 0.0;
        for start in (0..trajectory.len()).step_by(UPDATE_CHUNK) {
            let end = (start + UPDATE_CHUNK).min(trajectory.len());
            let chunk_loss = policy_loss(
                &self.policy,
                &trajectory.observations[start..end],
                &trajectory.actions[start..end],
                &advantages[start..end],
            );
            loss += chunk_loss.clone().into_scalar().elem::<f32>();
            let grads = GradientsParams::from_grads(chunk_loss.backward(), &self.policy);
            accumulated.accumulate(&self.policy, grads);
        }
        self.policy =
            self.optimizer
                .step(self.learning_rate, self.policy.clone(), accumulated.grads());
        loss
    }

    /// The current policy without autodiff, for evaluation and saving.
    pub fn inference_policy(&self) -> Policy<B::InnerBackend> {
        self.policy.valid()
    }
}
