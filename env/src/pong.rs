//! ALE Pong with the defaults of Gymnasium's `ALE/Pong-v5`.

use crate::emulator::{Emulator, EmulatorSettings};
use crate::observation::preprocess_into;
use crate::{EnvError, Environment, Info, Observation, Step, INPUT_SIZE};

/// Height of an Atari screen.
pub const SCREEN_HEIGHT: usize = 210;
/// Width of an Atari screen.
pub const SCREEN_WIDTH: usize = 160;

/// Raw ALE action ids.
const NOOP: i32 = 0;
const FIRE: i32 = 1;
const RIGHT: i32 = 3;
const LEFT: i32 = 4;
const RIGHT_FIRE: i32 = 11;
const LEFT_FIRE: i32 = 12;

/// Which actions the agent chooses from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ActionSet {
    /// The paper's two: up (ALE RIGHT) and down (ALE LEFT).
    #[default]
    Paper,
    /// Pong's full minimal set: NOOP, FIRE, RIGHT, LEFT, RIGHTFIRE, LEFTFIRE.
    Minimal,
}

impl ActionSet {
    /// The raw ALE ids, in the order of the agent's action indices.
    pub fn ale_actions(self) -> &'static [i32] {
        match self {
            ActionSet::Paper => &[RIGHT, LEFT],
            ActionSet::Minimal => &[NOOP, FIRE, RIGHT, LEFT, RIGHT_FIRE, LEFT_FIRE],
        }
    }
}

/// Settings of a [`Pong`] environment; the defaults are those of `ALE/Pong-v5`.
#[derive(Debug, Clone, PartialEq)]
pub struct PongConfig {
    /// Emulator frames per step; the step's reward is the sum of theirs.
    pub frameskip: u32,
    /// Probability that the emulator repeats the previous frame's action, decided every frame.
    pub sticky_action_probability: f32,
    /// Seed of the emulator's random generator.
    pub seed: u64,
    /// Steps after which an episode ends as truncated; `None` plays whole games.
    pub max_steps: Option<u64>,
    /// The emulator's own frame cap per episode (108,000 in Pong-v5), also a truncation.
    pub max_frames_per_episode: u32,
    pub action_set: ActionSet,
    /// Keep the raw RGB frame in each observation (for videos).
    pub keep_frame: bool,
}

impl Default for PongConfig {
    fn default() -> Self {
        Self {
            frameskip: 4,
            sticky_action_probability: 0.25,
            seed: 0,
            max_steps: None,
            max_frames_per_episode: 108_000,
            action_set: ActionSet::Paper,
            keep_frame: false,
        }
    }
}

impl PongConfig {
    fn validate(&self) -> Result<(), EnvError> {
        if self.frameskip == 0 {
            return Err(EnvError::InvalidConfig(
                "frameskip must be at least 1".into(),
            ));
        }
        if !(0.0..=1.0).contains(&self.sticky_action_probability) {
            return Err(EnvError::InvalidConfig(format!(
                "sticky action probability {} is outside [0, 1]",
                self.sticky_action_probability
            )));
        }
        if self.max_steps == Some(0) {
            return Err(EnvError::InvalidConfig(
                "max_steps must be at least 1".into(),
            ));
        }
        if self.max_frames_per_episode > i32::MAX as u32 {
            return Err(EnvError::InvalidConfig(
                "max_frames_per_episode is too large".into(),
            ));
        }
        Ok(())
    }

    fn emulator_settings(&self, seed: u64) -> EmulatorSettings {
        EmulatorSettings {
            frame_skip: self.frameskip,
            repeat_action_probability: self.sticky_action_probability,
            random_seed: ale_seed(seed),
            max_frames_per_episode: self.max_frames_per_episode,
        }
    }
}

/// ALE takes a positive `int` seed (0 means "seed from the clock"): map any u64 onto 1..=i32::MAX.
fn ale_seed(seed: u64) -> i32 {
    // splitmix64, so that nearby seeds give unrelated emulator streams.
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    1 + (z % i32::MAX as u64) as i32
}

/// Atari Pong; the agent plays the right paddle.
pub struct Pong {
    config: PongConfig,
    emulator: Emulator,
    screen: Vec<u8>,
    info: Info,
    over: bool,
}

impl Pong {
    /// Creates the environment and loads the ROM, seeded with `config.seed`.
    pub fn new(config: PongConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let emulator = Emulator::pong(&config.emulator_settings(config.seed))?;
        let mut pong = Self {
            config,
            emulator,
            screen: vec![0; SCREEN_HEIGHT * SCREEN_WIDTH * 3],
            info: Info::default(),
            over: true,
        };
        pong.info.total_frames = pong.emulator.frame_number();
        Ok(pong)
    }

    pub fn config(&self) -> &PongConfig {
        &self.config
    }

    /// The latest info.
    pub fn info(&self) -> Info {
        self.info
    }

    fn observe(&mut self) -> Observation {
        self.emulator.screen_rgb(&mut self.screen);
        let mut active = Vec::with_capacity(64);
        preprocess_into(&self.screen, &mut active);
        let observation = Observation::from_sorted_active(active, INPUT_SIZE);
        if self.config.keep_frame {
            observation.with_frame(self.screen.clone())
        } else {
            observation
        }
    }
}

impl Environment for Pong {
    fn reset(&mut self, seed: Option<u64>) -> Result<(Observation, Info), EnvError> {
        match seed {
            // Reloading the ROM re-seeds ALE's generator, as Gymnasium's reset(seed=...) does.
            Some(seed) => self
                .emulator
                .load_pong(&self.config.emulator_settings(seed))?,
            None => self.emulator.reset_game(),
        }
        self.over = false;
        self.info = Info {
            total_frames: self.emulator.frame_number(),
            episode_frames: self.emulator.episode_frame_number(),
            ..Info::default()
        };
        Ok((self.observe(), self.info))
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        let actions = self.config.action_set.ale_actions();
        let &ale_action = actions.get(action).ok_or(EnvError::InvalidAction {
            action,
            num_actions: actions.len(),
        })?;
        if self.over {
            return Err(EnvError::EpisodeOver);
        }
        // ALE repeats the action for `frameskip` frames, deciding sticky actions on each frame,
        // and sums the frames' rewards; a frame's Pong reward is the change in score difference.
        let reward = self.emulator.act(ale_action);
        match reward {
            r if r > 0 => self.info.agent_points += r as u32,
            r if r < 0 => self.info.computer_points += (-r) as u32,
            _ => {}
        }
        self.info.episode_steps += 1;
        self.info.episode_frames = self.emulator.episode_frame_number();
        self.info.total_frames = self.emulator.frame_number();

        let terminated = self.info.agent_points >= 21 || self.info.computer_points >= 21;
        let truncated = !terminated
            && (self.emulator.is_game_over()
                || self
                    .config
                    .max_steps
                    .is_some_and(|cap| self.info.episode_steps >= cap));
        self.over = terminated || truncated;
        Ok(Step {
            observation: self.observe(),
            reward: reward as f32,
            terminated,
            truncated,
            info: self.info,
        })
    }

    fn num_actions(&self) -> usize {
        self.config.action_set.ale_actions().len()
    }

    fn observation_size(&self) -> usize {
        INPUT_SIZE
    }
}
