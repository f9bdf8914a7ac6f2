//! Playing Pong with a policy, for training, evaluation and recording alike: what plays
//! ([`GamePolicy`], and [`ActorCriticPolicy`] with its value), how an action is chosen, the
//! seeds of each episode of a run, and one episode played from a reset into a [`Trajectory`].
//! The threads that own the emulators are [`EmulatorThreads`].

mod threads;

use std::sync::Arc;

use model::{Activations, ActorCriticWeights, PolicyWeights};
use pong_env::{EnvError, Environment, Info, Observation};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub use threads::EmulatorThreads;

/// One episode played by the policy: what the update needs, and how it ended.
#[derive(Debug, Clone, Default)]
pub struct Trajectory {
    /// s_t, for t = 0..T.
    pub observations: Vec<Observation>,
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

/// A policy as the emulators play it, in training, evaluation and recording alike: pi(. | s)
/// of one observation.
pub trait GamePolicy {
    /// The actions it chooses among (its action set's size).
    fn num_actions(&self) -> usize;
    /// Inputs of an observation it takes.
    fn input_size(&self) -> usize;
    /// Hidden activations its forward pass writes per step, kept for a written-out gradient
    /// (0 where the update recomputes them).
    fn kept_hidden(&self) -> usize;
    /// pi(. | s) into `probabilities`, and the kept activations into `hidden`.
    fn forward(&self, observation: &Observation, hidden: &mut [f32], probabilities: &mut [f32]);
}

/// A policy with its value V(s), as A2C and PPO's emulator threads each hold it: a batch of
/// observations at a time (a thread's emulators in step), with each one's log-probabilities.
pub trait ActorCriticPolicy: GamePolicy + Clone + Send + 'static {
    /// For each observation, pi(. | s) and log pi(. | s) into its [`Activations`], and V(s)
    /// into `values`.
    fn evaluate(&self, observations: &[&Observation], out: &mut [Activations], values: &mut [f32]);
}

/// The paper's network: its sparse forward pass, its hidden layer kept for the written gradient.
impl GamePolicy for PolicyWeights {
    fn num_actions(&self) -> usize {
        PolicyWeights::num_actions(self)
    }

    fn input_size(&self) -> usize {
        PolicyWeights::input_size(self)
    }

    fn kept_hidden(&self) -> usize {
        self.hidden_size()
    }

    fn forward(&self, observation: &Observation, hidden: &mut [f32], probabilities: &mut [f32]) {
        self.forward_into(observation.active(), hidden, probabilities);
    }
}

/// The written-out actor-critic: one sparse forward pass per observation.
impl GamePolicy for Arc<ActorCriticWeights> {
    fn num_actions(&self) -> usize {
        self.policy.num_actions()
    }

    fn input_size(&self) -> usize {
        self.policy.input_size()
    }

    /// None: A2C and PPO's updates run the network forward again.
    fn kept_hidden(&self) -> usize {
        0
    }

    fn forward(&self, observation: &Observation, _hidden: &mut [f32], probabilities: &mut [f32]) {
        let mut out = Activations::default();
        ActorCriticWeights::forward(self, observation.active(), &mut out);
        probabilities.copy_from_slice(&out.probabilities);
    }
}

impl ActorCriticPolicy for Arc<ActorCriticWeights> {
    fn evaluate(&self, observations: &[&Observation], out: &mut [Activations], values: &mut [f32]) {
        for ((observation, out), value) in observations.iter().zip(out).zip(values) {
            *value = ActorCriticWeights::forward(self, observation.active(), out);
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
    policy: &(impl GamePolicy + ?Sized),
    choice: ActionChoice,
    rng: &mut impl Rng,
    env_seed: Option<u64>,
    keep: Keep,
) -> Result<Trajectory, EnvError> {
    let (mut observation, _) = env.reset(env_seed)?;
    let mut trajectory = Trajectory::default();
    let mut hidden = vec![0.0; policy.kept_hidden()];
    let mut probabilities = vec![0.0; policy.num_actions()];
    loop {
        policy.forward(&observation, &mut hidden, &mut probabilities);
        let action = choose_action(&probabilities, choice, rng);
        let step = env.step(action)?;
        trajectory.rewards.push(step.reward);
        if keep == Keep::Trajectory {
            trajectory.observations.push(observation);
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

/// Seeds of episode `episode` (0-based) of a run: derived, so that a resumed run plays
/// exactly the episodes an uninterrupted one would.
pub fn episode_seeds(seed: u64, episode: u64) -> (u64, u64) {
    let mix = |x: u64| {
        let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let base = mix(seed ^ mix(episode));
    (mix(base ^ 1), mix(base ^ 2))
}

/// Plays episode `episode` (0-based) of a run seeded `seed` with `policy`, sampling actions
/// and keeping what the update needs.
pub fn play_episode(
    seed: u64,
    episode: u64,
    env: &mut impl Environment,
    policy: &(impl GamePolicy + ?Sized),
) -> Result<Trajectory, EnvError> {
    let (sampling_seed, env_seed) = episode_seeds(seed, episode);
    let mut rng = ChaCha8Rng::seed_from_u64(sampling_seed);
    sample_trajectory(
        env,
        policy,
        ActionChoice::Sample,
        &mut rng,
        Some(env_seed),
        Keep::Trajectory,
    )
}
