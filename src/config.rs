//! The hyperparameters of one agent, each defined once, in the [`settings!`] list below.
//!
//! From that list come [`TrainingConfig`], the Burn config a run saves as `config.json`, and
//! [`Settings`], the same fields as optional overrides: what an experiment file's agent or
//! `train`'s flags give. A config is resolved once from the defaults and its layers of
//! settings ([`resolve`]), and checked there, once.

use std::fmt;
use std::str::FromStr;

use burn::config::Config;
use serde::de::{Deserializer, MapAccess};
use serde::{Deserialize, Serialize};

pub use checks::{resolve, Problems};
pub use pong_env::{ActionSet, ObservationKind};

mod checks;

/// The baseline subtracted from the reward-to-go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Baseline {
    /// b = 0 (the paper's agents 1 and 2).
    #[default]
    None,
    /// b = the mean over the trajectory of R_t (agents 3 and 4).
    Mean,
}

/// The optimizer of the update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// Adam, betas 0.9 / 0.999, eps 1e-8 (the paper).
    #[default]
    Adam,
    /// RMSProp, decay 0.99, eps 1e-5 outside the square root, no momentum (Karpathy's pg-pong).
    Rmsprop,
}

/// The algorithm that trains the policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// REINFORCE, the paper's Algorithm 1: one update per episode (or per
    /// `trajectories_per_update` episodes) from its reward-to-go.
    #[default]
    Reinforce,
    /// Advantage actor-critic: PPO's loop with one epoch, one minibatch and no clipping.
    A2c,
    /// Proximal policy optimisation (CleanRL's `ppo_atari.py`): rollouts of `rollout_steps` on
    /// `num_envs` emulators, GAE, `update_epochs` x `minibatches` steps on the clipped loss.
    Ppo,
}

/// How the update's gradient is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum GradientPath {
    /// Backpropagation written out over the active inputs, from the activations kept while
    /// sampling: the CPU's fast path.
    #[default]
    Written,
    /// Burn's autodiff through the policy module, on the backend, batched over the steps.
    Autodiff,
}

/// The network of the policy (and of its value).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Network {
    /// The paper's: one hidden layer of `hidden_size` ReLU units on the sparse inputs.
    #[default]
    Mlp,
    /// The Atari papers' three convolutions and `hidden_size` units on 4 x 84 x 84 pixels
    /// (`observation = "atari"`), trained with A2C or PPO through Burn's autodiff.
    Conv,
}

/// Where the learned value V(s) of A2C and PPO reads its features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ValueHead {
    /// The policy's hidden layer, trained by both losses (CleanRL's shared trunk).
    #[default]
    Shared,
    /// A hidden layer of its own, `value_hidden_size` units.
    Separate,
}

/// Adam's settings, the paper's (PyTorch's defaults).
pub const ADAM_BETAS: (f32, f32) = (0.9, 0.999);
pub const ADAM_EPSILON: f32 = 1e-8;
/// RMSProp's decay of its mean square and the epsilon added to its root (Karpathy's pg-pong:
/// `g / (sqrt(cache) + 1e-5)`; Burn adds it outside the root too).
pub const RMSPROP_DECAY: f32 = 0.99;
pub const RMSPROP_EPSILON: f32 = 1e-5;

/// Defines [`TrainingConfig`] and [`Settings`] from one list of fields: each field's doc
/// comment, its flag's extra `clap` attributes, its name, type and default (Burn's
/// `#[config(default = ...)]` syntax).
macro_rules! settings {
    ($(
        $(#[doc = $doc:literal])+
        $(#[arg($($arg:tt)*)])*
        $field:ident: $ty:ty = $default:literal,
    )+) => {
        /// Everything that defines a training run of one agent. The defaults are the paper's.
        #[derive(Config, Debug, PartialEq)]
        pub struct TrainingConfig {
            $(
                $(#[doc = $doc])+
                #[config(default = $default)]
                pub $field: $ty,
            )+
        }

        /// The fields of [`TrainingConfig`], each optional: a layer of values on top of the
        /// defaults or of another layer. Experiment files give one per agent; `train`'s flags
        /// are one (`--gamma 0.9`, `--max-steps 0` for whole games, a bare `--normalize-advantages`).
        #[derive(Debug, Clone, Default, PartialEq, clap::Args)]
        pub struct Settings {
            $(
                $(#[doc = $doc])+
                #[arg(long $(, $($arg)*)*)]
                pub $field: Option<<$ty as Setting>::Given>,
            )+
        }

        impl Settings {
            /// The name of every field, in the config's order.
            pub const FIELDS: &'static [&'static str] = &[$(stringify!($field)),+];

            /// Sets in `config` every field this layer gives.
            pub fn apply(&self, config: &mut TrainingConfig) {
                $(
                    if let Some(given) = &self.$field {
                        config.$field.set(given.clone());
                    }
                )+
            }

            /// Reads the value of the field `key` from `map` into this layer; `false` when
            /// no field has that name (the caller reports it).
            pub fn read_field<'de, M: MapAccess<'de>>(
                &mut self,
                key: &str,
                map: &mut M,
            ) -> Result<bool, M::Error> {
                match key {
                    $(stringify!($field) => self.$field = Some(map.next_value()?),)+
                    _ => return Ok(false),
                }
                Ok(true)
            }
        }
    };
}

settings! {
    /// Episodes to train for (the run ends at these or at `max_frames`, whichever comes first).
    episodes: u64 = 20000,
    /// Discount factor of the reward-to-go.
    gamma: f64 = 0.99,
    /// The optimizer's learning rate (the paper's Adam: 1e-4).
    learning_rate: f64 = 1e-4,
    /// Hidden units of the policy.
    hidden_size: usize = 200,
    /// Steps after which an episode is cut off; none plays whole games (0 on the command line).
    #[arg(value_name = "N", value_parser = parse_step_cap)]
    max_steps: Option<u64> = "None",
    /// The baseline b subtracted from the reward-to-go: none (b = 0) or the trajectory's mean.
    baseline: Baseline = "Baseline::None",
    /// Seed of the network's initialisation, the action sampling and the emulator.
    seed: u64 = 0,
    /// Episodes between checkpoints (one is also written at the end).
    checkpoint_every: u64 = 100,
    /// Emulator frames per step.
    frameskip: u32 = 4,
    /// Probability that the emulator repeats the previous action on a frame.
    sticky_action_probability: f32 = 0.25,
    /// No-op starts: each episode begins after 1 to N NOOP frames (the field's 30); 0 starts
    /// every game on the same frame, as Pong-v5.
    #[arg(value_name = "N")]
    noop_max: u32 = 0,
    /// Trajectories sampled (on as many emulators and threads) for each update; 1 is the paper.
    #[arg(value_name = "N")]
    trajectories_per_update: usize = 1,
    /// What the policy sees: the frame (the paper), the difference of frames, both, or both and
    /// the previous action.
    observation: ObservationKind = "ObservationKind::Frame",
    /// The actions the policy chooses from: the paper's up and down, those and NOOP, or
    /// Pong's minimal six.
    action_set: ActionSet = "ActionSet::Paper",
    /// Scale the advantages of each update to zero mean and unit variance.
    #[arg(num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    normalize_advantages: bool = false,
    /// Restart the reward-to-go at each point scored: a point ends the credit of the rally.
    #[arg(num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    restart_return_at_point: bool = false,
    /// The optimizer of the update.
    optimizer: OptimizerKind = "OptimizerKind::Adam",
    /// Scale the update's gradient down to this L2 norm when it is longer.
    #[arg(value_name = "NORM")]
    max_grad_norm: Option<f64> = "None",
    /// Evaluate the policy every this many episodes (greedy and sampled), into evaluations.csv.
    #[arg(value_name = "N")]
    eval_every: Option<u64> = "None",
    /// Games of each such evaluation.
    #[arg(value_name = "N")]
    eval_games: u64 = 10,
    /// Keep a copy of the policy every this many minutes of training, in snapshots/ (for
    /// comparing runs at the same training time).
    #[arg(value_name = "MINUTES")]
    snapshot_every_minutes: Option<f64> = "None",
    /// The algorithm: reinforce (the paper's), a2c or ppo (a policy with a learned value).
    algorithm: Algorithm = "Algorithm::Reinforce",
    /// The gradient written out on the sparse inputs, or by Burn's autodiff (every algorithm).
    gradient: GradientPath = "GradientPath::Written",
    /// Emulator frames to train for at most (all episodes' frames); none: `episodes` alone.
    #[arg(value_name = "N")]
    max_frames: Option<u64> = "None",
    /// a2c/ppo: emulators playing at once, spread over every core.
    #[arg(value_name = "N")]
    num_envs: usize = 8,
    /// a2c/ppo: steps each emulator plays per update (the rollout's horizon T).
    #[arg(value_name = "T")]
    rollout_steps: usize = 128,
    /// a2c/ppo: lambda of the generalised advantage estimate.
    gae_lambda: f64 = 0.95,
    /// ppo: passes over each rollout.
    #[arg(value_name = "K")]
    update_epochs: usize = 4,
    /// ppo: minibatches each pass is split into (an optimizer step each).
    #[arg(value_name = "M")]
    minibatches: usize = 4,
    /// ppo: epsilon of the clipped surrogate (and of the value clipping).
    clip_coef: f64 = 0.1,
    /// ppo: clip the value's change from its rollout value in the value loss.
    #[arg(num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    clip_value_loss: bool = true,
    /// a2c/ppo: coefficient of the value loss.
    value_coef: f64 = 0.5,
    /// a2c/ppo: coefficient of the entropy bonus.
    entropy_coef: f64 = 0.01,
    /// a2c/ppo: anneal the learning rate linearly to 0 over the run (episodes or max_frames).
    #[arg(num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    anneal_lr: bool = true,
    /// a2c/ppo: anneal the entropy coefficient linearly to 0 over the run, as the learning rate.
    #[arg(num_args = 0..=1, default_missing_value = "true", value_name = "BOOL")]
    anneal_entropy: bool = false,
    /// ppo: end an update's epochs early once the approximate KL passes this.
    #[arg(value_name = "KL")]
    target_kl: Option<f64> = "None",
    /// a2c/ppo: the value reads the policy's hidden layer (shared) or one of its own.
    value_head: ValueHead = "ValueHead::Shared",
    /// a2c/ppo: hidden units of the value's own layer (value_head = separate).
    value_hidden_size: usize = 200,
    /// The policy's network: the paper's on sparse inputs (mlp), or the Atari papers'
    /// convolutions on pixels (conv: observation = atari, algorithm a2c or ppo, gradient =
    /// autodiff).
    network: Network = "Network::Mlp",
}

/// How a value given for a field sets it.
pub trait Setting {
    /// What is given: the field's own type, or for an optional field [`OrNone`] of its value.
    type Given: Clone;
    fn set(&mut self, given: Self::Given);
}

macro_rules! plain_settings {
    ($($ty:ty),+) => {$(
        impl Setting for $ty {
            type Given = $ty;
            fn set(&mut self, given: $ty) {
                *self = given;
            }
        }
    )+};
}
plain_settings!(
    u64,
    u32,
    usize,
    f32,
    f64,
    bool,
    Baseline,
    OptimizerKind,
    ObservationKind,
    ActionSet,
    Algorithm,
    ValueHead,
    Network,
    GradientPath
);

impl<U: Clone> Setting for Option<U> {
    type Given = OrNone<U>;
    fn set(&mut self, given: OrNone<U>) {
        *self = given.0;
    }
}

/// A value given for an optional field: `Some` value, or `None` to leave it unset. Files give
/// only values (TOML has no null); on the command line `none` unsets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrNone<U>(pub Option<U>);

impl<U: FromStr> FromStr for OrNone<U>
where
    U::Err: fmt::Display,
{
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "none" {
            return Ok(Self(None));
        }
        s.parse().map(|v| Self(Some(v))).map_err(|e| format!("{e}"))
    }
}

impl<'de, U: Deserialize<'de>> Deserialize<'de> for OrNone<U> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        U::deserialize(deserializer).map(|v| Self(Some(v)))
    }
}

/// `--max-steps N`: 0 (or none) plays whole games.
fn parse_step_cap(s: &str) -> Result<OrNone<u64>, String> {
    let OrNone(cap) = s.parse::<OrNone<u64>>()?;
    Ok(OrNone(cap.filter(|&n| n > 0)))
}

/// The most hidden units a policy may have: its first layer, its gradient and the optimizer's
/// state then take about 1 GB with frame differences' 12,800 inputs.
pub const MAX_HIDDEN_SIZE: usize = 4096;
/// The most emulators A2C and PPO may play at once.
pub const MAX_ENVS: usize = 256;
/// The most steps one rollout of A2C or PPO may hold (num_envs x rollout_steps): their
/// observations and values are kept for the update.
pub const MAX_ROLLOUT: usize = 1 << 20;

impl TrainingConfig {
    /// Reads a config saved by a run. Fields the file lacks (it may come from an older
    /// version of this program) take their defaults, which are the paper's and those the
    /// older version used.
    pub fn read(path: &std::path::Path) -> anyhow::Result<Self> {
        use anyhow::Context;
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("could not read {}", path.display()))?;
        let saved: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{} is not valid JSON", path.display()))?;
        let mut merged = serde_json::to_value(TrainingConfig::new())?;
        if let (Some(merged), Some(saved)) = (merged.as_object_mut(), saved.as_object()) {
            for (key, value) in saved {
                merged.insert(key.clone(), value.clone());
            }
        }
        serde_json::from_value(merged)
            .with_context(|| format!("{} is not a training config", path.display()))
    }

    /// The value head's own hidden units: none when it shares the policy's.
    pub fn value_hidden(&self) -> Option<usize> {
        match self.value_head {
            ValueHead::Shared => None,
            ValueHead::Separate => Some(self.value_hidden_size),
        }
    }

    /// The threads training keeps busy: a trajectory each with REINFORCE, and with A2C and
    /// PPO its emulators, spread over every core there is.
    pub fn threads(&self) -> usize {
        match self.algorithm {
            Algorithm::Reinforce => self.trajectories_per_update,
            Algorithm::A2c | Algorithm::Ppo => self.num_envs,
        }
    }

    /// The rules of the game the run trains under.
    pub fn rules(&self) -> pong_env::GameRules {
        pong_env::GameRules {
            frameskip: self.frameskip,
            sticky_action_probability: self.sticky_action_probability,
            noop_max: self.noop_max,
        }
    }

    /// The Pong environment this config trains in.
    pub fn pong(&self) -> pong_env::PongConfig {
        pong_env::PongConfig {
            rules: self.rules(),
            seed: self.seed,
            max_steps: self.max_steps,
            observation: self.observation,
            action_set: self.action_set,
            ..pong_env::PongConfig::default()
        }
    }
}

#[cfg(test)]
mod tests;
