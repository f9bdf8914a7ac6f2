//! Pong for Burn's own reinforcement-learning crates.
//!
//! [`PongEnv`] implements [`burn_rl::Environment`] over [`pong_env::Pong`], so that burn-rl's
//! policies and burn-train's RL learner can drive the same emulator, preprocessing and rules
//! (Pong-v5's by default) as this project's own training. Its state is the paper's sparse
//! observation with the game's [`Info`]; its actions are the paper's two. [`PongStates`] and
//! [`PongActions`] are their batches ([`burn_rl::Batchable`]), what a policy takes and gives.
//!
//! Each episode's seed is the next number of a generator seeded with the environment's seed,
//! so a run through this adapter is reproducible and two seeds play different episodes.

use burn_rl::{Batchable, Environment, StepResult};
use pong_env::{ActionSet, EnvError, Environment as _, Info, Observation, Pong, PongConfig};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One of the paper's two actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PongAction {
    Up,
    Down,
}

impl PongAction {
    /// Its index in the paper's action set (as the project's policies number their outputs).
    pub fn index(self) -> usize {
        match self {
            PongAction::Up => 0,
            PongAction::Down => 1,
        }
    }

    /// The action of an index of the paper's action set: 0 is up, anything else down.
    pub fn from_index(index: usize) -> Self {
        if index == 0 {
            PongAction::Up
        } else {
            PongAction::Down
        }
    }
}

/// What the agent sees after a reset or a step.
#[derive(Debug, Clone, PartialEq)]
pub struct PongState {
    /// The preprocessed screen (or its change, with a difference observation).
    pub observation: Observation,
    /// Points, steps and frames so far.
    pub info: Info,
}

/// Pong as a [`burn_rl::Environment`].
pub struct PongEnv {
    pong: Pong,
    /// Where each episode's seed comes from.
    seeds: ChaCha8Rng,
    episodes: u64,
    state: PongState,
    over: bool,
}

impl PongEnv {
    /// Pong under `config` (its action set must be the paper's), its first episode begun;
    /// the episodes' seeds are drawn from a generator seeded with `seed`.
    pub fn new(config: PongConfig, seed: u64) -> Result<Self, EnvError> {
        if config.action_set != ActionSet::Paper {
            return Err(EnvError::InvalidConfig(
                "the burn-rl adapter plays the paper's two actions: use ActionSet::Paper".into(),
            ));
        }
        let mut pong = Pong::new(config)?;
        let mut seeds = ChaCha8Rng::seed_from_u64(seed);
        let (observation, info) = pong.reset(Some(seeds.next_u64()))?;
        Ok(Self {
            pong,
            seeds,
            episodes: 1,
            state: PongState { observation, info },
            over: false,
        })
    }

    /// Episodes begun so far.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    fn begin_episode(&mut self) {
        let seed = self.seeds.next_u64();
        // Only emulator start-up can fail, and it succeeded in `new`.
        let (observation, info) = self
            .pong
            .reset(Some(seed))
            .expect("a reset of a running emulator succeeds");
        self.episodes += 1;
        self.state = PongState { observation, info };
        self.over = false;
    }
}

impl Environment for PongEnv {
    type State = PongState;
    type Action = PongAction;

    /// Pong-v5's frame cap (108,000 frames) bounds an episode's steps at any frame skip.
    const MAX_STEPS: usize = 108_000;

    fn state(&self) -> PongState {
        self.state.clone()
    }

    /// One step; stepping an episode that is over first begins the next one.
    fn step(&mut self, action: PongAction) -> StepResult<PongState> {
        if self.over {
            self.begin_episode();
        }
        // The action is one of the paper's two and the episode is running: the step holds.
        let step = self
            .pong
            .step(action.index())
            .expect("a paper action on a running episode");
        self.over = step.done();
        self.state = PongState {
            observation: step.observation,
            info: step.info,
        };
        StepResult {
            next_state: self.state.clone(),
            reward: f64::from(step.reward),
            done: step.terminated,
            truncated: step.truncated,
        }
    }

    fn reset(&mut self) {
        self.begin_episode();
    }
}

/// A batch of states, what a policy's `forward` and `action` take.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PongStates(pub Vec<PongState>);

impl From<PongState> for PongStates {
    fn from(state: PongState) -> Self {
        PongStates(vec![state])
    }
}

impl Batchable for PongStates {
    fn batch(batches: Vec<Self>) -> Self {
        PongStates(batches.into_iter().flat_map(|b| b.0).collect())
    }

    fn unbatch(self) -> Vec<Self> {
        self.0.into_iter().map(PongStates::from).collect()
    }
}

/// A batch of actions, what a policy's `action` gives.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PongActions(pub Vec<PongAction>);

impl From<PongAction> for PongActions {
    fn from(action: PongAction) -> Self {
        PongActions(vec![action])
    }
}

/// The action of a batch of one (what an environment runner unbatches to).
impl From<PongActions> for PongAction {
    fn from(actions: PongActions) -> Self {
        assert_eq!(actions.0.len(), 1, "an action for one environment");
        actions.0[0]
    }
}

impl Batchable for PongActions {
    fn batch(batches: Vec<Self>) -> Self {
        PongActions(batches.into_iter().flat_map(|b| b.0).collect())
    }

    fn unbatch(self) -> Vec<Self> {
        self.0.into_iter().map(PongActions::from).collect()
    }
}
