//! The N emulators of A2C and PPO, spread over threads, each playing its own stream of
//! episodes, T steps per rollout, with the policy of the update. A thread's emulators play in
//! step: the policy evaluates all their observations at once (a batch for a network on the
//! backend, [`ActorCriticPolicy`]), then each takes its action.
//!
//! Emulator k's j-th episode (from 0) is episode `j N + k` of the run's seeds
//! ([`episode_seeds`]): its sticky actions and its action sampling depend on the run's seed, k
//! and j alone, so the rollouts do not depend on how the emulators are spread over threads,
//! and an episode in progress at a checkpoint is replayed exactly from its seed and its
//! actions so far ([`EmulatorState`]).

use anyhow::{anyhow, bail, Result};
use model::Activations;
use pong_env::{EnvError, Environment, Info, Observation};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::algorithm::Episode;
use crate::checkpoint::EmulatorState;
use crate::gae::Next;
use crate::play::{choose_action, episode_seeds, ActionChoice, ActorCriticPolicy, EmulatorThreads};

/// What one emulator played in a rollout: per step t, s_t, a_t, log pi_old(a_t | s_t),
/// V_old(s_t), r_t and how the step ended.
#[derive(Debug, Clone, Default)]
pub struct Segment {
    pub observations: Vec<Observation>,
    pub actions: Vec<usize>,
    pub log_probabilities: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub nexts: Vec<Next>,
    /// V of the observation the next rollout starts from.
    pub bootstrap: f32,
    /// The episodes that ended in it.
    pub finished: Vec<Finished>,
    /// Where the emulator stands after it.
    pub state: EmulatorState,
}

/// An episode that ended in a rollout.
#[derive(Debug, Clone)]
pub struct Finished {
    /// The rollout's step it ended at.
    pub step: usize,
    /// Its steps and total reward, the part played before the rollout included.
    pub steps: u64,
    pub total_reward: f32,
    /// The environment's info after its last step.
    pub info: Info,
}

impl Finished {
    /// Its row in the run's metrics, with the update's `loss`.
    pub fn episode(&self, loss: f32) -> Episode {
        Episode {
            steps: self.steps,
            total_reward: self.total_reward,
            info: self.info,
            loss,
        }
    }
}

/// One emulator with its episode in progress.
struct Emulator<E> {
    env: E,
    seed: u64,
    /// k, and N.
    index: u64,
    count: u64,
    /// Episodes begun, the one in progress included.
    started: u64,
    /// The action sampling of the episode in progress.
    rng: ChaCha8Rng,
    observation: Observation,
    /// The episode's actions, steps and reward so far.
    actions: Vec<u8>,
    steps: u64,
    reward: f32,
}

impl<E: Environment> Emulator<E> {
    /// Emulator `index` of `count`, at the start of its first episode, or where `state` says
    /// (its episode in progress replayed).
    fn new(
        env: E,
        seed: u64,
        index: u64,
        count: u64,
        state: Option<&EmulatorState>,
    ) -> Result<Self> {
        let mut emulator = Self {
            env,
            seed,
            index,
            count,
            started: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
            observation: Observation::default(),
            actions: Vec::new(),
            steps: 0,
            reward: 0.0,
        };
        match state {
            Some(state) if state.started > 0 => {
                emulator.started = state.started - 1;
                emulator.begin_episode()?;
                emulator.replay(&state.actions)?;
            }
            _ => emulator.begin_episode()?,
        }
        Ok(emulator)
    }

    /// Resets into its next episode, seeded as episode `j N + k` of the run.
    fn begin_episode(&mut self) -> Result<(), EnvError> {
        let (sampling_seed, env_seed) =
            episode_seeds(self.seed, self.started * self.count + self.index);
        self.rng = ChaCha8Rng::seed_from_u64(sampling_seed);
        let (observation, _) = self.env.reset(Some(env_seed))?;
        self.observation = observation;
        self.started += 1;
        self.actions.clear();
        self.steps = 0;
        self.reward = 0.0;
        Ok(())
    }

    /// Plays `actions` from the episode's start, drawing from the sampling generator as the
    /// choice of each did.
    fn replay(&mut self, actions: &[u8]) -> Result<()> {
        for &action in actions {
            let _: f32 = self.rng.random();
            let step = self.env.step(action as usize)?;
            if step.done() {
                bail!(
                    "emulator {}: replaying its episode in progress, the episode ended early; \
                     the checkpoint does not match this environment",
                    self.index
                );
            }
            self.actions.push(action);
            self.steps += 1;
            self.reward += step.reward;
            self.observation = step.observation;
        }
        Ok(())
    }

    /// Takes step `t` of the rollout into `segment` with the action the policy's `evaluation`
    /// of the current observation samples; goes on into a new episode when this one ends.
    /// `value_of` gives V of the last observation of a cut episode, to bootstrap from.
    fn step(
        &mut self,
        t: usize,
        evaluation: &Activations,
        value: f32,
        segment: &mut Segment,
        value_of: impl FnOnce(&Observation) -> f32,
    ) -> Result<()> {
        let action = choose_action(
            &evaluation.probabilities,
            ActionChoice::Sample,
            &mut self.rng,
        );
        let step = self.env.step(action)?;
        let (done, terminated, info) = (step.done(), step.terminated, step.info);
        segment
            .observations
            .push(std::mem::replace(&mut self.observation, step.observation));
        segment.actions.push(action);
        segment
            .log_probabilities
            .push(evaluation.log_probabilities[action]);
        segment.values.push(value);
        segment.rewards.push(step.reward);
        self.actions.push(action as u8);
        self.steps += 1;
        self.reward += step.reward;
        if done {
            // A game's end has no value after it; a cut episode bootstraps from V of its last
            // observation.
            segment.nexts.push(if terminated {
                Next::Terminated
            } else {
                Next::Truncated(value_of(&self.observation))
            });
            segment.finished.push(Finished {
                step: t,
                steps: self.steps,
                total_reward: self.reward,
                info,
            });
            self.begin_episode()?;
        } else {
            segment.nexts.push(Next::Continues);
        }
        Ok(())
    }

    /// Where it stands, for a checkpoint.
    fn state(&self) -> EmulatorState {
        EmulatorState {
            started: self.started,
            actions: self.actions.clone(),
        }
    }
}

/// Plays `steps` steps on each of a thread's `emulators` in step with `policy`, going on into
/// new episodes as episodes end.
fn play<E: Environment, P: ActorCriticPolicy>(
    emulators: &mut [(usize, Emulator<E>)],
    policy: &P,
    steps: usize,
) -> Result<Vec<(usize, Segment)>> {
    let n = emulators.len();
    let mut segments = vec![Segment::default(); n];
    let mut evaluations = vec![Activations::default(); n];
    let mut values = vec![0.0; n];
    let evaluate_all = |emulators: &[(usize, Emulator<E>)],
                        evaluations: &mut [Activations],
                        values: &mut [f32]| {
        let observations: Vec<&Observation> =
            emulators.iter().map(|(_, e)| &e.observation).collect();
        policy.evaluate(&observations, evaluations, values);
    };
    let mut single = [Activations::default()];
    let value_of = |observation: &Observation, single: &mut [Activations; 1]| {
        let mut value = [0.0];
        policy.evaluate(&[observation], single, &mut value);
        value[0]
    };
    for t in 0..steps {
        evaluate_all(emulators, &mut evaluations, &mut values);
        for (((_, emulator), segment), (evaluation, &value)) in emulators
            .iter_mut()
            .zip(&mut segments)
            .zip(evaluations.iter().zip(&values))
        {
            emulator.step(t, evaluation, value, segment, |o| value_of(o, &mut single))?;
        }
    }
    evaluate_all(emulators, &mut evaluations, &mut values);
    Ok(emulators
        .iter()
        .zip(segments)
        .zip(values)
        .map(|(((k, emulator), mut segment), value)| {
            segment.bootstrap = value;
            segment.state = emulator.state();
            (*k, segment)
        })
        .collect())
}

/// A rollout request: T steps with this policy.
struct Job<P> {
    policy: P,
    steps: usize,
}

/// Threads that each own some of the N emulators (emulator k on thread k mod threads) and play
/// a rollout on each when asked.
pub struct Emulators<P> {
    threads: EmulatorThreads<Job<P>, Vec<(usize, Segment)>>,
}

impl<P: ActorCriticPolicy> Emulators<P> {
    /// Starts `threads` threads in `scope` holding `count` emulators made by `make_env`, each
    /// at the start of its first episode or where `states` (from a checkpoint; empty for a new
    /// run) leaves it, and waits until every emulator is ready. An emulator that could not be
    /// made is reported by the first rollout.
    pub fn start<'scope, E: Environment + 'scope>(
        scope: &'scope std::thread::Scope<'scope, '_>,
        make_env: &'scope (dyn Fn() -> Result<E, EnvError> + Sync),
        seed: u64,
        count: usize,
        threads: usize,
        states: &[EmulatorState],
    ) -> Self {
        let threads = threads.clamp(1, count.max(1));
        let states = states.to_vec();
        // Thread w's emulators, w, w + threads, ..., each at the start of its first episode
        // or where the checkpoint left it (its episode in progress replayed).
        let make = move |w: usize| -> Result<Vec<(usize, Emulator<E>)>> {
            (w..count)
                .step_by(threads)
                .map(|k| {
                    let env =
                        make_env().map_err(|e| anyhow!("could not start an emulator: {e}"))?;
                    let emulator = Emulator::new(env, seed, k as u64, count as u64, states.get(k))?;
                    Ok((k, emulator))
                })
                .collect()
        };
        let work = |emulators: &mut Vec<(usize, Emulator<E>)>, Job { policy, steps }: Job<P>| {
            play(emulators, &policy, steps)
        };
        Self {
            threads: EmulatorThreads::start(scope, threads, make, work),
        }
    }

    /// A rollout of `steps` steps with `policy` on every emulator, in emulator order.
    pub fn rollout(&self, policy: &P, steps: usize) -> Result<Vec<Segment>> {
        let jobs = (0..self.threads.len()).map(|_| Job {
            policy: policy.clone(),
            steps,
        });
        let mut all: Vec<(usize, Segment)> =
            self.threads.run(jobs)?.into_iter().flatten().collect();
        all.sort_by_key(|(k, _)| *k);
        Ok(all.into_iter().map(|(_, s)| s).collect())
    }
}
