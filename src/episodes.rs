//! Playing episodes with a policy: the trajectories that training learns from and the games
//! that evaluation counts, seeded per episode, on one emulator or on several threads at once.
//! The policy is the paper's network's weight copy or any [`EpisodePolicy`] (the convolutional
//! network on the backend); A2C and PPO's emulators play a [`RolloutPolicy`], with its value.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;

use anyhow::Result;
use model::{Activations, ActorCriticSnapshot, PolicySnapshot};
use pong_env::{EnvError, Environment, Info, Observation};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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

/// A policy that episodes are sampled with, as the sampling threads share it: pi(. | s) of one
/// observation, with the hidden activations a written-out gradient needs.
pub trait EpisodePolicy: Send + Sync + 'static {
    fn num_actions(&self) -> usize;
    /// Hidden activations kept per step for the update (0 where the update recomputes them).
    fn kept_hidden(&self) -> usize;
    /// pi(. | s) into `probabilities`, and the kept activations into `hidden`.
    fn forward(&self, observation: &Observation, hidden: &mut [f32], probabilities: &mut [f32]);
}

/// The paper's network: its sparse forward pass, its hidden layer kept for the written gradient.
impl EpisodePolicy for PolicySnapshot {
    fn num_actions(&self) -> usize {
        PolicySnapshot::num_actions(self)
    }

    fn kept_hidden(&self) -> usize {
        self.hidden_size()
    }

    fn forward(&self, observation: &Observation, hidden: &mut [f32], probabilities: &mut [f32]) {
        self.forward_into(observation.active(), hidden, probabilities);
    }
}

/// The policy a rollout plays, as each emulator thread holds it: for a batch of observations,
/// each one's action probabilities and log-probabilities (into its [`Activations`]) and its
/// value V(s).
pub trait RolloutPolicy: Clone + Send + 'static {
    fn evaluate(&self, observations: &[&Observation], out: &mut [Activations], values: &mut [f32]);
}

/// The written-out network: one sparse forward pass per observation.
impl RolloutPolicy for Arc<ActorCriticSnapshot> {
    fn evaluate(&self, observations: &[&Observation], out: &mut [Activations], values: &mut [f32]) {
        for ((observation, out), value) in observations.iter().zip(out).zip(values) {
            *value = self.forward(observation.active(), out);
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
    policy: &(impl EpisodePolicy + ?Sized),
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
    policy: &(impl EpisodePolicy + ?Sized),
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

/// Episodes `first..first + n` of a run seeded `seed`, played with `policy`: the first on this
/// thread's emulator, the others on the workers'.
pub fn sample_batch<P: EpisodePolicy>(
    seed: u64,
    env: &mut impl Environment,
    workers: &Workers<P>,
    policy: &Arc<P>,
    first: u64,
    n: usize,
) -> Result<Vec<Trajectory>> {
    for (k, worker) in workers.jobs.iter().enumerate().take(n - 1) {
        worker
            .send(Job {
                seed,
                episode: first + 1 + k as u64,
                policy: Arc::clone(policy),
            })
            .map_err(|_| anyhow::anyhow!("a sampling thread stopped"))?;
    }
    let mut trajectories = vec![play_episode(seed, first, env, policy.as_ref())?];
    for worker in workers.results.iter().take(n - 1) {
        let result = worker
            .recv()
            .map_err(|_| anyhow::anyhow!("a sampling thread stopped"))?;
        trajectories.push(result?);
    }
    Ok(trajectories)
}

/// A request to a sampling thread: play this episode with this policy.
struct Job<P> {
    seed: u64,
    episode: u64,
    policy: Arc<P>,
}

/// Threads that each own an emulator and play the episodes they are sent.
pub struct Workers<P> {
    jobs: Vec<Sender<Job<P>>>,
    results: Vec<Receiver<Result<Trajectory>>>,
}

impl<P: EpisodePolicy> Workers<P> {
    /// Starts `count` threads in `scope`, each with an emulator made by `make_env`, and waits
    /// until every emulator is made.
    pub fn start<'scope, E: Environment>(
        scope: &'scope std::thread::Scope<'scope, '_>,
        make_env: &'scope (dyn Fn() -> Result<E, EnvError> + Sync),
        count: usize,
    ) -> Self {
        let (mut jobs, mut results) = (Vec::new(), Vec::new());
        let (ready_tx, ready_rx) = channel::<()>();
        for _ in 0..count {
            let (job_tx, job_rx) = channel::<Job<P>>();
            let (result_tx, result_rx) = channel();
            let ready_tx = ready_tx.clone();
            scope.spawn(move || {
                // The emulator is made on the thread that uses it (ALE is not Send).
                let mut env = make_env();
                let _ = ready_tx.send(());
                drop(ready_tx);
                for job in job_rx {
                    let result = match &mut env {
                        Ok(env) => play_episode(job.seed, job.episode, env, &*job.policy)
                            .map_err(Into::into),
                        Err(e) => Err(anyhow::anyhow!("could not start an emulator: {e}")),
                    };
                    if result_tx.send(result).is_err() {
                        return;
                    }
                }
            });
            jobs.push(job_tx);
            results.push(result_rx);
        }
        // Each worker says when its emulator is made (or failed to be: the error comes with
        // its first result).
        drop(ready_tx);
        for _ in 0..count {
            if ready_rx.recv().is_err() {
                break; // a worker died before its emulator was made
            }
        }
        Self { jobs, results }
    }
}
