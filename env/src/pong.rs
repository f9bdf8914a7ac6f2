//! ALE Pong with the defaults of Gymnasium's `ALE/Pong-v5`.

use crate::atari::{max_of, resize_84, FrameStack, ATARI_INPUT_SIZE};
use crate::emulator::{Emulator, EmulatorSettings, EmulatorState};
use crate::observation::{preprocess_indexed, preprocess_into, Pixel};
use crate::rules::GameRules;
use crate::{EnvError, Environment, Info, Observation, Step, INPUT_SIZE};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Height of an Atari screen.
pub const SCREEN_HEIGHT: usize = 210;
/// Width of an Atari screen.
pub const SCREEN_WIDTH: usize = 160;

/// ALE's legal actions, ids 0 to 17.
pub const ALE_ACTIONS: usize = 18;

/// Raw ALE action ids.
const NOOP: i32 = 0;
const FIRE: i32 = 1;
const RIGHT: i32 = 3;
const LEFT: i32 = 4;
const RIGHT_FIRE: i32 = 11;
const LEFT_FIRE: i32 = 12;

/// Which actions the agent chooses from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum ActionSet {
    /// The paper's two: up (ALE RIGHT) and down (ALE LEFT). The paddle cannot stay still,
    /// only alternate.
    #[default]
    Paper,
    /// The paper's two and NOOP, so that the paddle can hold its place.
    PaperNoop,
    /// Pong's full minimal set, as the field's agents play: NOOP, FIRE, RIGHT, LEFT, RIGHTFIRE,
    /// LEFTFIRE.
    Minimal,
}

impl ActionSet {
    /// Every set, in the order of their sizes.
    pub const ALL: [ActionSet; 3] = [ActionSet::Paper, ActionSet::PaperNoop, ActionSet::Minimal];

    /// The raw ALE ids, in the order of the agent's action indices.
    pub fn ale_actions(self) -> &'static [i32] {
        match self {
            ActionSet::Paper => &[RIGHT, LEFT],
            ActionSet::PaperNoop => &[NOOP, RIGHT, LEFT],
            ActionSet::Minimal => &[NOOP, FIRE, RIGHT, LEFT, RIGHT_FIRE, LEFT_FIRE],
        }
    }
}

/// What an observation shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum ObservationKind {
    /// The paper's: the current preprocessed frame, 6,400 inputs.
    #[default]
    Frame,
    /// The change since the previous step's frame, 2 x 6,400 inputs (see
    /// [`crate::frame_difference`]); the first observation of an episode is empty.
    Difference,
    /// The frame beside its difference, 3 x 6,400 inputs: inputs 0..6,400 are the frame, the
    /// rest [`crate::frame_difference`]'s two channels. The frame shows a paddle at rest, which
    /// a difference alone loses (with NOOP among the actions it can hold still).
    #[serde(rename = "frame-and-difference")]
    FrameAndDifference,
    /// The frame, its difference and the agent's previous action, 3 x 6,400 + 18 inputs: the
    /// first 19,200 as [`ObservationKind::FrameAndDifference`]'s, then one input per ALE
    /// action id, 1 for the action the agent chose at the previous step (NOOP at an episode's
    /// start). Under sticky actions that action goes on for a random part of the next step,
    /// which the frames show only once it has moved the paddle.
    #[serde(rename = "frame-difference-and-action")]
    FrameDifferenceAndAction,
    /// The DQN and PPO Atari papers' pixels for a convolutional policy (see [`crate::atari`]):
    /// the last four 84 x 84 gray images, each the maximum of its step's last two frames.
    Atari,
}

impl ObservationKind {
    /// Inputs of an observation of this kind.
    pub fn size(self) -> usize {
        match self {
            ObservationKind::Frame => INPUT_SIZE,
            ObservationKind::Difference => 2 * INPUT_SIZE,
            ObservationKind::FrameAndDifference => 3 * INPUT_SIZE,
            ObservationKind::FrameDifferenceAndAction => 3 * INPUT_SIZE + ALE_ACTIONS,
            ObservationKind::Atari => ATARI_INPUT_SIZE,
        }
    }
}

/// Settings of a [`Pong`] environment; the defaults are those of `ALE/Pong-v5`.
#[derive(Debug, Clone, PartialEq)]
pub struct PongConfig {
    /// Frameskip, sticky actions, no-op starts.
    pub rules: GameRules,
    /// Seed of the emulator's random generator.
    pub seed: u64,
    /// Steps after which an episode ends as truncated; `None` plays whole games.
    pub max_steps: Option<u64>,
    /// The emulator's own frame cap per episode (108,000 in Pong-v5), also a truncation.
    pub max_frames_per_episode: u32,
    pub action_set: ActionSet,
    /// Keep the raw RGB frame in each observation (for videos).
    pub keep_frame: bool,
    pub observation: ObservationKind,
}

impl Default for PongConfig {
    fn default() -> Self {
        Self {
            rules: GameRules::default(),
            seed: 0,
            max_steps: None,
            max_frames_per_episode: 108_000,
            action_set: ActionSet::Paper,
            keep_frame: false,
            observation: ObservationKind::Frame,
        }
    }
}

impl PongConfig {
    fn validate(&self) -> Result<(), EnvError> {
        if let Some(problem) = self.rules.problems().into_iter().next() {
            return Err(EnvError::InvalidConfig(problem.to_string()));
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

    /// ALE itself plays one frame per call with no sticky actions: both are done here, frame
    /// by frame with ALE's rule, so that re-seeding an episode is a generator reset instead of
    /// a ROM reload (about 100 ms). With no randomness of its own, Pong in ALE is a function
    /// of the actions, so its seed does not matter.
    fn emulator_settings(&self) -> EmulatorSettings {
        EmulatorSettings {
            frame_skip: 1,
            repeat_action_probability: 0.0,
            random_seed: 1,
            max_frames_per_episode: self.max_frames_per_episode,
        }
    }
}

/// The state an episode starts from, saved after ALE's first reset, with what it showed.
struct Start {
    state: EmulatorState,
    observation: Observation,
    /// The preprocessed screen, for the first difference.
    frame: Option<Vec<u32>>,
    /// The first 84 x 84 image, which fills the stack of an Atari observation.
    image: Option<Vec<u8>>,
}

/// Atari Pong; the agent plays the right paddle.
pub struct Pong {
    config: PongConfig,
    emulator: Emulator,
    /// Decides the sticky actions; seeded by `config.seed` and by `reset(Some(seed))`.
    rng: ChaCha8Rng,
    /// The action the emulator played on the last frame (what a sticky frame repeats).
    previous_action: i32,
    /// The ALE id of the action the agent chose at the last step (NOOP at an episode's start).
    previous_choice: i32,
    screen: Vec<u8>,
    /// The screen as palette indices, and the red of each palette entry met so far: most steps
    /// are preprocessed from the indices, without converting the screen to RGB.
    indices: Vec<u8>,
    /// What each palette index preprocesses to, learnt from the RGB screens seen.
    palette: [Pixel; 256],
    /// The last preprocessed frame, for observations with a difference (`None` right after a
    /// reset).
    previous_frame: Option<Vec<u32>>,
    /// Atari observations: the last images (empty right after a reset), and the gray screen
    /// of the step's last frame but one (`None` when the step had a single frame).
    images: FrameStack,
    gray: Vec<u8>,
    before_last: Option<Vec<u8>>,
    /// The state right after ALE's first reset, with the observation it gave. ALE's reset
    /// emulates about 70 frames and resets the whole machine (several ms); returning to this
    /// state takes microseconds and starts the same game (tested against ALE's reset). The
    /// saved state holds no screen, hence the saved observation.
    start: Option<Start>,
    /// Frames of the episodes before the current one (restoring rewinds ALE's own counters).
    frames_before_episode: u64,
    info: Info,
    over: bool,
}

impl Pong {
    /// Creates the environment and loads the ROM, seeded with `config.seed`.
    pub fn new(config: PongConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let emulator = Emulator::pong(&config.emulator_settings())?;
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            previous_action: NOOP,
            previous_choice: NOOP,
            config,
            emulator,
            screen: vec![0; SCREEN_HEIGHT * SCREEN_WIDTH * 3],
            indices: vec![0; SCREEN_HEIGHT * SCREEN_WIDTH],
            palette: [Pixel::Unknown; 256],
            previous_frame: None,
            images: FrameStack::default(),
            gray: vec![0; SCREEN_HEIGHT * SCREEN_WIDTH],
            before_last: None,
            start: None,
            frames_before_episode: 0,
            info: Info::default(),
            over: true,
        })
    }

    pub fn config(&self) -> &PongConfig {
        &self.config
    }

    /// The latest info.
    pub fn info(&self) -> Info {
        self.info
    }

    /// The raw ALE action id the emulator played on the last frame, which is what a sticky
    /// frame repeats: the agent's choice unless the sticky rule kept the previous one; a no-op
    /// (0) after a reset, before the episode's first frame.
    pub fn last_frame_action(&self) -> i32 {
        self.previous_action
    }

    /// Starts an episode as [`Environment::reset`] does, but through ALE's own reset of the
    /// emulator as it stands instead of a return to the saved start; the saved start is kept.
    /// The reference `reset` is tested against; not for use otherwise (several ms a call).
    #[doc(hidden)]
    pub fn reset_through_ale(
        &mut self,
        seed: Option<u64>,
    ) -> Result<(Observation, Info), EnvError> {
        self.begin_episode(seed);
        self.emulator.reset_game();
        self.previous_frame = None;
        self.images.clear();
        let mut observation = self.observe();
        if self.config.rules.noop_max > 0 {
            observation = self.start_after_noops();
        }
        Ok((observation, self.episode_started()))
    }

    /// The no-op start: 1 to `noop_max` NOOP frames (drawn before any sticky action, so that
    /// without no-ops the generator is as it was); the episode's first observation is the one
    /// after them, with no difference, as at any start.
    fn start_after_noops(&mut self) -> Observation {
        let noops = self.rng.random_range(1..=self.config.rules.noop_max);
        for _ in 0..noops {
            self.emulator.act(NOOP);
        }
        self.previous_frame = None;
        self.images.clear();
        self.observe()
    }

    /// What every reset does before the emulator's.
    fn begin_episode(&mut self, seed: Option<u64>) {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.frames_before_episode = self.info.total_frames;
        // As ALE's reset does: the next sticky frame repeats nothing but a no-op.
        self.previous_action = NOOP;
        self.previous_choice = NOOP;
        self.over = false;
        self.before_last = None;
    }

    /// The info at the start of an episode, once the emulator is reset.
    fn episode_started(&mut self) -> Info {
        let episode_frames = self.emulator.episode_frame_number();
        self.info = Info {
            total_frames: self.frames_before_episode + episode_frames,
            episode_frames,
            ..Info::default()
        };
        self.info
    }

    fn observe(&mut self) -> Observation {
        if self.config.observation == ObservationKind::Atari {
            return self.observe_pixels();
        }
        let mut active = Vec::with_capacity(64);
        let indexed = !self.config.keep_frame && {
            self.emulator.screen_indices(&mut self.indices);
            preprocess_indexed(&self.indices, &self.palette, &mut active)
        };
        if !indexed {
            self.emulator.screen_rgb(&mut self.screen);
            preprocess_into(&self.screen, &mut active);
            if !self.config.keep_frame {
                // Learn this screen's colours (indices were read just above).
                for (&i, rgb) in self.indices.iter().zip(self.screen.chunks_exact(3)) {
                    self.palette[i as usize] = Pixel::of_red(rgb[0]);
                }
            }
        }
        let observation = match self.config.observation {
            ObservationKind::Frame => Observation::from_sorted_active(active, INPUT_SIZE),
            ObservationKind::Difference => {
                let difference = match &self.previous_frame {
                    Some(previous) => crate::frame_difference(previous, &active),
                    None => Vec::new(),
                };
                self.previous_frame = Some(active);
                Observation::from_sorted_active(difference, 2 * INPUT_SIZE)
            }
            kind @ (ObservationKind::FrameAndDifference
            | ObservationKind::FrameDifferenceAndAction) => {
                let difference = match &self.previous_frame {
                    Some(previous) => crate::frame_difference(previous, &active),
                    None => Vec::new(),
                };
                let shifted = difference.into_iter().map(|i| i + INPUT_SIZE as u32);
                let mut inputs: Vec<u32> = active.iter().copied().chain(shifted).collect();
                if kind == ObservationKind::FrameDifferenceAndAction {
                    inputs.push((3 * INPUT_SIZE) as u32 + self.previous_choice as u32);
                }
                self.previous_frame = Some(active);
                Observation::from_sorted_active(inputs, kind.size())
            }
            ObservationKind::Atari => unreachable!("observed as pixels above"),
        };
        if self.config.keep_frame {
            observation.with_frame(self.screen.clone())
        } else {
            observation
        }
    }

    /// The Atari observation: the screen's luminance, its maximum with the step's frame
    /// before (sprites flicker), shrunk to 84 x 84 and stacked on the last three.
    fn observe_pixels(&mut self) -> Observation {
        self.emulator.screen_grayscale(&mut self.gray);
        let image = match self.before_last.take() {
            Some(before) => resize_84(&max_of(&before, &self.gray), SCREEN_HEIGHT, SCREEN_WIDTH),
            None => resize_84(&self.gray, SCREEN_HEIGHT, SCREEN_WIDTH),
        };
        if self.images.is_empty() {
            self.images.reset(image);
        } else {
            self.images.push(image);
        }
        let observation = Observation::from_pixels(self.images.stacked());
        if self.config.keep_frame {
            self.emulator.screen_rgb(&mut self.screen);
            observation.with_frame(self.screen.clone())
        } else {
            observation
        }
    }

    /// The first image of an episode, while it is the whole stack.
    fn first_image(&self) -> Option<Vec<u8>> {
        self.images.newest().map(<[u8]>::to_vec)
    }
}

/// Emulator frames per second of ALE alone on this thread: one `act` call per frame, as
/// [`Pong`] drives it, the action alternating every 32 frames; no sticky-action draws, no
/// screen read, no preprocessing. The ceiling every training loop is measured against.
pub fn raw_emulator_frames_per_second(
    config: &PongConfig,
    duration: std::time::Duration,
) -> Result<f64, EnvError> {
    config.validate()?;
    let mut emulator = Emulator::pong(&config.emulator_settings())?;
    let actions = config.action_set.ale_actions();
    let start = std::time::Instant::now();
    let mut frames = 0u64;
    while start.elapsed() < duration {
        for _ in 0..256 {
            emulator.act(actions[(frames / 32) as usize % actions.len()]);
            frames += 1;
            if emulator.is_game_over() {
                emulator.reset_game();
            }
        }
    }
    // Frames played by `act`, not counting the no-op frames ALE runs inside a reset.
    Ok(frames as f64 / start.elapsed().as_secs_f64())
}

impl Environment for Pong {
    fn reset(&mut self, seed: Option<u64>) -> Result<(Observation, Info), EnvError> {
        self.begin_episode(seed);
        let observation = match &self.start {
            Some(start) => {
                self.emulator.restore_state(&start.state);
                self.previous_frame = start.frame.clone();
                match &start.image {
                    Some(image) => self.images.reset(image.clone()),
                    None => self.images.clear(),
                }
                start.observation.clone()
            }
            None => {
                self.emulator.reset_game();
                self.previous_frame = None;
                self.images.clear();
                let observation = self.observe();
                self.start = Some(Start {
                    state: self.emulator.clone_state(),
                    observation: observation.clone(),
                    frame: self.previous_frame.clone(),
                    image: self.first_image(),
                });
                observation
            }
        };
        let observation = if self.config.rules.noop_max > 0 {
            self.start_after_noops()
        } else {
            observation
        };
        Ok((observation, self.episode_started()))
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
        self.previous_choice = ale_action;
        // The action is repeated for `frameskip` frames and their rewards summed; on each frame,
        // with the sticky probability, the previous frame's action is played instead (ALE's
        // rule). A frame's Pong reward is the change in the score difference.
        let p = self.config.rules.sticky_action_probability;
        let mut reward = 0;
        let atari = self.config.observation == ObservationKind::Atari;
        for frame in 0..self.config.rules.frameskip {
            if p == 0.0 || self.rng.random::<f32>() >= p {
                self.previous_action = ale_action;
            }
            reward += self.emulator.act(self.previous_action);
            if self.emulator.is_game_over() {
                break;
            }
            if atari && frame + 2 == self.config.rules.frameskip {
                // The frame before the step's last, for the maximum of the two.
                let mut before = std::mem::take(&mut self.gray);
                self.emulator.screen_grayscale(&mut before);
                self.gray = vec![0; SCREEN_HEIGHT * SCREEN_WIDTH];
                self.before_last = Some(before);
            }
        }
        match reward {
            r if r > 0 => self.info.agent_points += r as u32,
            r if r < 0 => self.info.computer_points += (-r) as u32,
            _ => {}
        }
        self.info.episode_steps += 1;
        self.info.episode_frames = self.emulator.episode_frame_number();
        self.info.total_frames = self.frames_before_episode + self.info.episode_frames;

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
        self.config.observation.size()
    }
}
