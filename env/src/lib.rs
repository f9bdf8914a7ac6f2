//! Atari Pong behind a gym-like environment trait.
//!
//! [`Environment`] has the shape of Gymnasium's `Env`: [`Environment::reset`] gives the first
//! observation, [`Environment::step`] gives observation, reward, terminated, truncated and info.
//! [`Pong`] implements it over the Arcade Learning Environment with the defaults of Gymnasium's
//! `ALE/Pong-v5`, and [`preprocess`] turns a screen into the paper's 6,400 binary inputs.
//!
//! [`atari`] has the DQN and PPO papers' preprocessing (84 x 84 luminance, four images stacked)
//! for convolutional policies.
//!
//! This crate knows nothing of neural networks: an [`Observation`] is a list of active inputs.

pub mod atari;
mod emulator;
mod observation;
mod pong;
mod rules;

pub use observation::{frame_difference, preprocess, Observation, INPUT_SIZE, PREPROCESSED_SIDE};
pub use pong::{
    raw_emulator_frames_per_second, ActionSet, ObservationKind, Pong, PongConfig, ALE_ACTIONS,
    SCREEN_HEIGHT, SCREEN_WIDTH,
};
pub use rules::{GameRules, Protocol, RuleProblem, RulesOverride, MAX_FRAMESKIP, MAX_NOOP};

/// What the environment reports beside each observation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Info {
    /// Points the agent (the right paddle) has scored in the current game.
    pub agent_points: u32,
    /// Points the computer (the left paddle) has scored in the current game.
    pub computer_points: u32,
    /// Steps taken since the last reset.
    pub episode_steps: u64,
    /// Emulator frames since the last reset.
    pub episode_frames: u64,
    /// Emulator frames since the environment was created.
    pub total_frames: u64,
}

/// The result of one [`Environment::step`].
#[derive(Debug, Clone)]
pub struct Step {
    pub observation: Observation,
    /// Sum of the rewards of the step's frames.
    pub reward: f32,
    /// The episode reached a terminal state (for Pong: one side reached 21).
    pub terminated: bool,
    /// The episode was cut off before a terminal state (a step or frame cap).
    pub truncated: bool,
    pub info: Info,
}

impl Step {
    /// Whether the episode is over, either way.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Errors of an environment.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("action {action} is outside the action set (0..{num_actions})")]
    InvalidAction { action: usize, num_actions: usize },
    #[error("invalid environment setting: {0}")]
    InvalidConfig(String),
    #[error("could not start the emulator with the bundled Pong ROM")]
    Rom(#[from] std::io::Error),
    #[error("step called on an episode that is over; call reset first")]
    EpisodeOver,
}

/// A gym-like environment with a discrete action space and sparse binary observations.
pub trait Environment {
    /// Starts a new episode; `Some(seed)` first re-seeds the environment's randomness.
    fn reset(&mut self, seed: Option<u64>) -> Result<(Observation, Info), EnvError>;
    /// Applies `action` (an index into the action set).
    fn step(&mut self, action: usize) -> Result<Step, EnvError>;
    /// Number of actions in the action set.
    fn num_actions(&self) -> usize;
    /// Number of inputs of an observation (the length of its dense form).
    fn observation_size(&self) -> usize;
}
