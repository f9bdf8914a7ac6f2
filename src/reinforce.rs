//! REINFORCE as the paper states it: sample a trajectory from the policy, compute the
//! reward-to-go (Algorithm 2), subtract a baseline, and take one Adam step on
//! L = sum_t -log pi(a_t | s_t) * (R_t - b). The loop that strings these together is
//! [`crate::train::train`].

use std::sync::Arc;

use burn::module::AutodiffModule;
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{
    Adam, AdamConfig, GradientsAccumulator, GradientsParams, Optimizer, RmsProp, RmsPropConfig,
};
use burn::prelude::*;
use burn::record::{FullPrecisionSettings, NamedMpkBytesRecorder, Recorder};
use burn::tensor::backend::AutodiffBackend;
use model::{ActiveInputs, Policy, PolicyGradient, PolicySnapshot};
use pong_env::{EnvError, Environment, Info};
use rand::Rng;

use crate::config::{Baseline, OptimizerKind, ADAM_BETAS, ADAM_EPSILON, RMSPROP_DECAY};

/// One episode played by the policy: what the update needs, and how it ended.
#[derive(Debug, Clone, Default)]
pub struct Trajectory {
    /// s_t as active inputs, for t = 0..T.
    pub observations: Vec<Vec<u32>>,
    /// a_t, indices into the action set.
    pub actions: Vec<usize>,
    /// r_{t+1}, the reward that followed a_t.
    pub rewards: Vec<f32>,
    /// The policy's hidden activations at each s_t, `hidden_size` per step, kept from sampling
    /// for the gradient (empty when only the outcome was recorded).
    pub hidden: Vec<f32>,
    /// pi(. | s_t), `num_actions` per step, likewise.
    pub probabilities: Vec<f32>,
    /// The environment's info after the last step.
    pub info: Info,
    /// The game ended (rather than being cut off).
    pub terminated: bool,
}

impl Trajectory {
    /// Steps played.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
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

/// What [`sample_trajectory`] keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Keep {
    /// Everything the update needs: observations, actions, rewards and activations.
    Trajectory,
    /// Only the rewards and the final info (evaluation).
    Outcome,
}

/// Plays one episode from a reset (re-seeded with `env_seed` when given) until the game ends
/// or the environment cuts it off, choosing each action from `policy`.
pub fn sample_trajectory(
    env: &mut impl Environment,
    policy: &PolicySnapshot,
    choice: ActionChoice,
    rng: &mut impl Rng,
    env_seed: Option<u64>,
    keep: Keep,
) -> Result<Trajectory, EnvError> {
    let (mut observation, _) = env.reset(env_seed)?;
    let mut trajectory = Trajectory::default();
    let mut hidden = vec![0.0; policy.hidden_size()];
    let mut probabilities = vec![0.0; policy.num_actions()];
    loop {
        policy.forward_into(observation.active(), &mut hidden, &mut probabilities);
        let action = choose_action(&probabilities, choice, rng);
        let step = env.step(action)?;
        trajectory.rewards.push(step.reward);
        if keep == Keep::Trajectory {
            trajectory.observations.push(observation.into_active());
            trajectory.actions.push(action);
            trajectory.hidden.extend_from_slice(&hidden);
            trajectory.probabilities.extend_from_slice(&probabilities);
        }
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
    policy: &PolicySnapshot,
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
    policy: &PolicySnapshot,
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
        loss += policy.accumulate_gradient(gradient, s, hidden, probabilities, action, advantage);
    }
    loss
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

/// An update that produced a number that is not finite.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum NotFinite {
    #[error("the loss ({loss}) or its gradient is not a finite number")]
    Gradient { loss: f32 },
    #[error("a parameter of the policy became infinite or NaN after the update")]
    Parameters,
}

/// The optimizer of an agent, with its state.
pub enum AgentOptimizer<B: AutodiffBackend> {
    Adam(OptimizerAdaptor<Adam, Policy<B>, B>),
    RmsProp(OptimizerAdaptor<RmsProp, Policy<B>, B>),
}

fn state_recorder() -> NamedMpkBytesRecorder<FullPrecisionSettings> {
    NamedMpkBytesRecorder::new()
}

impl<B: AutodiffBackend> AgentOptimizer<B> {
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
                    .with_epsilon(ADAM_EPSILON)
                    .init(),
            ),
        }
    }

    fn step(
        &mut self,
        learning_rate: f64,
        policy: Policy<B>,
        gradients: GradientsParams,
    ) -> Policy<B> {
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
    pub fn shared_snapshot(&self) -> Arc<PolicySnapshot> {
        Arc::clone(&self.snapshot)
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

    /// One optimizer step on the loss of `trajectory` (sampled with the current policy)
    /// weighted by `advantages`; returns the loss.
    pub fn update(
        &mut self,
        trajectory: &Trajectory,
        advantages: &[f32],
    ) -> Result<f32, NotFinite> {
        Ok(self.update_batch(&[(trajectory, advantages)])?[0])
    }

    /// One optimizer step on the summed loss of several trajectories, each with its
    /// advantages; returns each trajectory's loss. A loss, gradient or resulting parameter that
    /// is not a finite number is an error: the step is not taken, or the agent must be dropped.
    pub fn update_batch(&mut self, batch: &[(&Trajectory, &[f32])]) -> Result<Vec<f32>, NotFinite> {
        if batch.is_empty() {
            return Ok(Vec::new());
        }
        let mut gradient = std::mem::take(&mut self.gradient);
        gradient.clear();
        let losses: Vec<f32> = batch
            .iter()
            .map(|(trajectory, advantages)| {
                add_loss_gradient(&self.snapshot, trajectory, advantages, &mut gradient)
            })
            .collect();
        let result = self.step_along(&mut gradient, &losses);
        self.gradient = gradient;
        result.map(|()| losses)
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

    /// The loss of `trajectory` and its gradient through Burn's autodiff, chunk by chunk: the
    /// reference that [`loss_gradient`] is tested against.
    pub fn autodiff_gradients(
        &self,
        trajectory: &Trajectory,
        advantages: &[f32],
    ) -> (f32, GradientsParams) {
        let mut accumulated = GradientsAccumulator::<Policy<B>>::new();
        let mut loss = 0.0;
        for start in (0..trajectory.len()).step_by(UPDATE_CHUNK) {
            let end = (start + UPDATE_CHUNK).min(trajectory.len());
            let chunk_loss = policy_loss(
                self.policy(),
                &trajectory.observations[start..end],
                &trajectory.actions[start..end],
                &advantages[start..end],
            );
            loss += chunk_loss.clone().into_scalar().elem::<f32>();
            let grads = GradientsParams::from_grads(chunk_loss.backward(), self.policy());
            accumulated.accumulate(self.policy(), grads);
        }
        (loss, accumulated.grads())
    }

    /// The current policy without autodiff, for evaluation and saving.
    pub fn inference_policy(&self) -> Policy<B::InnerBackend> {
        self.policy().valid()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};
    use model::PolicyConfig;

    type B = Autodiff<NdArray>;

    fn assert_close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn reward_to_go_by_hand() {
        // R4 = -1, R3 = 0 + 0.5(-1), R2 = 1 + 0.5(-0.5), R1 = 0.5(0.75), R0 = 0.5(0.375).
        assert_close(
            &reward_to_go(&[0.0, 0.0, 1.0, 0.0, -1.0], 0.5),
            &[0.1875, 0.375, 0.75, -0.5, -1.0],
        );
        assert_close(&reward_to_go(&[1.0, 1.0, 1.0], 0.99), &[2.9701, 1.99, 1.0]);
        // gamma = 0: each step keeps its own reward; gamma = 1: the sum of what follows.
        assert_close(&reward_to_go(&[1.0, -2.0, 3.0], 0.0), &[1.0, -2.0, 3.0]);
        assert_close(&reward_to_go(&[1.0, -2.0, 3.0], 1.0), &[2.0, 1.0, 3.0]);
        assert!(reward_to_go(&[], 0.99).is_empty());
    }

    #[test]
    fn the_mean_baseline_centres_the_advantages() {
        let returns = reward_to_go(&[0.0, 0.0, -1.0, 0.0, 1.0, 0.0, -1.0], 0.99);
        let centred = advantages(&returns, Baseline::Mean);
        assert!(centred.iter().sum::<f32>().abs() < 1e-5);
        let mean = returns.iter().sum::<f32>() / returns.len() as f32;
        assert_close(
            &centred.iter().map(|a| a + mean).collect::<Vec<_>>(),
            &returns,
        );
        assert_eq!(advantages(&returns, Baseline::None), returns);
    }

    fn small_policy() -> Policy<B> {
        PolicyConfig::new()
            .with_input_size(4)
            .with_hidden_size(3)
            .init::<B>(1, &Default::default())
    }

    fn dense_log_probs(policy: &Policy<B>, observations: &[Vec<u32>]) -> Vec<f32> {
        let device = Default::default();
        let mut data = vec![0f32; observations.len() * 4];
        for (row, active) in observations.iter().enumerate() {
            for &i in active {
                data[row * 4 + i as usize] = 1.0;
            }
        }
        let x = Tensor::<B, 2>::from_data(TensorData::new(data, [observations.len(), 4]), &device);
        policy
            .log_probabilities(x)
            .into_data()
            .convert::<f32>()
            .to_vec()
            .unwrap()
    }

    #[test]
    fn the_loss_is_the_summed_formula() {
        let policy = small_policy();
        let observations = vec![vec![0, 2], vec![1], vec![], vec![0, 1, 2, 3]];
        let actions = [0, 1, 1, 0];
        let weights = [2.0, -1.0, 0.5, 3.0];
        let log_probs = dense_log_probs(&policy, &observations);
        let expected: f32 = (0..4)
            .map(|t| -log_probs[t * 2 + actions[t]] * weights[t])
            .sum();
        let loss = policy_loss(&policy, &observations, &actions, &weights).into_scalar();
        assert!((loss - expected).abs() < 1e-5, "{loss} vs {expected}");
    }

    /// A trajectory of the given steps with the activations `policy` gives them.
    fn recorded(
        policy: &PolicySnapshot,
        observations: Vec<Vec<u32>>,
        actions: Vec<usize>,
    ) -> Trajectory {
        let (h, a) = (policy.hidden_size(), policy.num_actions());
        let mut trajectory = Trajectory {
            rewards: vec![0.0; actions.len()],
            ..Trajectory::default()
        };
        for s in &observations {
            let (mut hidden, mut probs) = (vec![0.0; h], vec![0.0; a]);
            policy.forward_into(s, &mut hidden, &mut probs);
            trajectory.hidden.extend(hidden);
            trajectory.probabilities.extend(probs);
        }
        trajectory.observations = observations;
        trajectory.actions = actions;
        trajectory
    }

    #[test]
    fn the_one_pass_gradient_equals_autodiff_over_chunks() {
        // Longer than a chunk, so that the autodiff reference accumulates several.
        let n = UPDATE_CHUNK + 37;
        let agent = Agent::new(small_policy(), 1e-2);
        let trajectory = recorded(
            agent.snapshot(),
            (0..n)
                .map(|t| vec![(t % 4) as u32, ((t / 4) % 4) as u32])
                .collect(),
            (0..n).map(|t| (t / 3) % 2).collect(),
        );
        let weights: Vec<f32> = (0..n).map(|t| ((t % 7) as f32 - 3.0) / 10.0).collect();
        let (loss, ours) = loss_gradient(agent.snapshot(), &trajectory, &weights);
        let (reference_loss, reference) = agent.autodiff_gradients(&trajectory, &weights);
        assert!(
            (loss - reference_loss).abs() < 1e-3,
            "{loss} vs {reference_loss}"
        );
        let whole = policy_loss(
            agent.policy(),
            &trajectory.observations,
            &trajectory.actions,
            &weights,
        );
        assert!((loss - whole.into_scalar()).abs() < 1e-3);
        let ours = ours.to_params(agent.policy());
        let policy = agent.policy();
        let get = |g: &GradientsParams| -> Vec<f32> {
            let mut v: Vec<f32> = g
                .get::<NdArray, 2>(policy.hidden.weight.id)
                .unwrap()
                .into_data()
                .to_vec()
                .unwrap();
            v.extend(
                g.get::<NdArray, 2>(policy.output.weight.id)
                    .unwrap()
                    .into_data()
                    .to_vec::<f32>()
                    .unwrap(),
            );
            for bias in [&policy.hidden.bias, &policy.output.bias] {
                let id = bias.as_ref().unwrap().id;
                v.extend(
                    g.get::<NdArray, 1>(id)
                        .unwrap()
                        .into_data()
                        .to_vec::<f32>()
                        .unwrap(),
                );
            }
            v
        };
        let (a, b) = (get(&ours), get(&reference));
        assert!(a.iter().any(|g| g.abs() > 1e-2));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-4 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }

    #[test]
    fn an_update_favours_actions_followed_by_positive_return() {
        let mut agent = Agent::new(small_policy(), 1e-2);
        // In state {0} action 0 was followed by +1; in state {1} action 1 by -1.
        let mut trajectory = recorded(agent.snapshot(), vec![vec![0], vec![1]], vec![0, 1]);
        trajectory.rewards = vec![1.0, -1.0];
        let probabilities = |agent: &Agent<B>| {
            (
                agent.snapshot().probabilities(&[0]),
                agent.snapshot().probabilities(&[1]),
            )
        };
        let before = probabilities(&agent);
        let advantages = advantages(&reward_to_go(&trajectory.rewards, 0.0), Baseline::None);
        agent.update(&trajectory, &advantages).unwrap();
        let after = probabilities(&agent);
        assert!(after.0[0] > before.0[0], "{before:?} -> {after:?}");
        assert!(after.1[1] < before.1[1], "{before:?} -> {after:?}");
        // The sampling copy follows the policy.
        assert_eq!(agent.snapshot(), &agent.policy().snapshot());
        assert!(agent.update_batch(&[]).unwrap().is_empty());
    }

    #[test]
    fn reward_to_go_restarting_at_each_point_by_hand() {
        // A point at t = 2 ends the credit from the point at t = 4.
        assert_close(
            &reward_to_go_per_point(&[0.0, 0.0, 1.0, 0.0, -1.0], 0.5),
            &[0.25, 0.5, 1.0, -0.5, -1.0],
        );
        // Without points in between it is the plain reward-to-go.
        assert_close(
            &reward_to_go_per_point(&[0.0, 0.0, 1.0], 0.9),
            &reward_to_go(&[0.0, 0.0, 1.0], 0.9),
        );
    }

    #[test]
    fn normalized_values_have_zero_mean_and_unit_variance() {
        let mut v = vec![1.0, 2.0, 3.0, 10.0];
        normalize(&mut v);
        let mean = v.iter().sum::<f32>() / 4.0;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / 4.0;
        assert!(mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-5);
        let mut same = vec![2.0; 3];
        normalize(&mut same);
        assert_eq!(same, vec![0.0; 3]);
    }

    #[test]
    fn a_batch_update_is_the_update_of_the_summed_losses() {
        let snapshot = small_policy().snapshot();
        let first = recorded(&snapshot, vec![vec![0], vec![1, 2]], vec![0, 1]);
        let second = recorded(&snapshot, vec![vec![3], vec![0, 3], vec![2]], vec![1, 1, 0]);
        let (wa, wb) = (vec![1.0, -0.5], vec![0.25, 2.0, -1.0]);
        let mut batched = Agent::new(small_policy(), 1e-2);
        let losses = batched
            .update_batch(&[(&first, &wa), (&second, &wb)])
            .unwrap();
        // By hand: the sum of the two gradients, one step.
        let (la, mut ga) = loss_gradient(&snapshot, &first, &wa);
        let (lb, gb) = loss_gradient(&snapshot, &second, &wb);
        assert_eq!(losses, vec![la, lb]);
        ga.add(&gb);
        let mut by_hand = Agent::new(small_policy(), 1e-2);
        by_hand.apply(&ga);
        assert_eq!(batched.snapshot(), by_hand.snapshot());
    }

    #[test]
    fn rmsprop_takes_its_own_step() {
        // From zero state, Adam's first step is lr * sign(g); RMSProp's (decay 0.99, no
        // momentum) is lr * g / sqrt(0.01 g^2) = 10 lr * sign(g).
        let snapshot = small_policy().snapshot();
        let t = recorded(&snapshot, vec![vec![0, 1], vec![2]], vec![0, 1]);
        let w = [1.0f32, -1.0];
        let step = |kind| {
            let mut agent = Agent::with_optimizer(small_policy(), 1e-3, kind, None);
            agent.update(&t, &w).unwrap();
            let before = small_policy().snapshot().input_weights(0);
            let after = agent.snapshot().input_weights(0);
            after
                .iter()
                .zip(before)
                .map(|(a, b)| a - b)
                .collect::<Vec<f32>>()
        };
        let (adam, rms) = (step(OptimizerKind::Adam), step(OptimizerKind::Rmsprop));
        for (a, r) in adam.iter().zip(&rms) {
            if a.abs() > 5e-4 {
                assert!((a.abs() - 1e-3).abs() < 1e-5, "adam {a}");
                assert!((r - 10.0 * a).abs() < 1e-4, "rmsprop {r} vs adam {a}");
            }
        }
    }

    #[test]
    fn clipping_scales_a_long_gradient_to_the_limit() {
        let snapshot = small_policy().snapshot();
        let t = recorded(&snapshot, vec![vec![0, 1], vec![2]], vec![0, 1]);
        let w = [100.0f32, -100.0];
        let (_, g) = loss_gradient(&snapshot, &t, &w);
        let norm = g.norm();
        assert!(norm > 1.0);
        // With RMSProp the step depends on the gradient's scale, so clipping shows.
        let step = |clip| {
            let mut agent =
                Agent::with_optimizer(small_policy(), 1e-3, OptimizerKind::Rmsprop, clip);
            agent.update(&t, &w).unwrap();
            agent.snapshot().clone()
        };
        assert_eq!(
            step(None),
            step(Some(norm * 2.0)),
            "a shorter gradient is left alone"
        );
        let mut clipped = g.clone();
        clipped.scale((1.0 / norm) as f32);
        assert!((clipped.norm() - 1.0).abs() < 1e-5);
        let mut by_hand = Agent::with_optimizer(small_policy(), 1e-3, OptimizerKind::Rmsprop, None);
        by_hand.apply(&clipped);
        let clipped_step = step(Some(1.0));
        assert_eq!(&clipped_step, by_hand.snapshot());
    }

    #[test]
    fn greedy_takes_the_most_likely_action_and_sampling_follows_the_distribution() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        assert_eq!(
            choose_action(&[0.2, 0.7, 0.1], ActionChoice::Greedy, &mut rng),
            1
        );
        let n = 20_000;
        let ones = (0..n)
            .filter(|_| choose_action(&[0.3, 0.7], ActionChoice::Sample, &mut rng) == 1)
            .count();
        assert!((ones as f64 / n as f64 - 0.7).abs() < 0.02);
    }
}
