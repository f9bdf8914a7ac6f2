//! An exported folder's `config.json`: the network, the observation and actions, the rules,
//! and every tensor's shape.

use std::path::Path;

use anyhow::{bail, Context, Result};
use model::portable::{self, Precision, TensorShapes};
use model::{ActorCriticConfig, ConvPolicyConfig, PolicyConfig};
use pong_env::atari::{ATARI_FRAMES, ATARI_SIDE};
use pong_env::{ActionSet, GameRules, ObservationKind};
use serde::{Deserialize, Serialize};

use super::{PortablePolicy, FORMAT};
use crate::config::Network;
use crate::eval::{action_set_for, observation_for};

/// Whether the policy has a value head, and which.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ValueHead {
    /// None (REINFORCE's policies): `fc1` and `fc2` alone.
    None,
    /// `critic` reads the policy's hidden units.
    Shared,
    /// `critic` reads a hidden layer of its own, `critic_fc1`.
    Own,
}

/// An exported `config.json`: everything needed to rebuild the observation and the policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PortableConfig {
    /// Always [`FORMAT`].
    pub format: String,
    /// This layout's version: 1.
    pub format_version: u32,
    /// `mlp` (the paper's network: `fc1`, ReLU, `fc2`, softmax) or `conv` (CleanRL's
    /// `ppo_atari.py` network).
    pub network: Network,
    /// What the network sees (see the README's "Observations"): `frame` is the paper's 80 x 80
    /// preprocessed frame flattened, `difference` and `frame-and-difference` add the change
    /// since the last step as two more channels of 6,400, `atari` is 4 stacked 84 x 84 images.
    pub observation: ObservationKind,
    /// The shape of one observation as the network takes it.
    pub observation_shape: Vec<usize>,
    /// The action set; output `i` of the network is `actions[i]`.
    pub action_set: ActionSet,
    /// ALE's name of each output's action, in output order.
    pub actions: Vec<String>,
    /// ALE's id of each output's action, in output order.
    pub ale_actions: Vec<i32>,
    /// Hidden units of the policy's hidden layer.
    pub hidden_size: usize,
    /// The value head (the convolutional network always has one, `critic`).
    pub value_head: ValueHead,
    /// Hidden units of the value's own layer, with `value_head = own`.
    pub value_hidden_size: Option<usize>,
    /// How `model.safetensors` stores its numbers.
    pub precision: Precision,
    /// The rules the agent was trained under, which `eval` and `record` play by default.
    pub rules: GameRules,
    /// Every tensor of `model.safetensors` with its PyTorch shape.
    pub tensors: TensorShapes,
}

impl PortableConfig {
    /// The config of `policy`'s network with the value head given.
    pub(super) fn new(
        policy: &PortablePolicy,
        precision: Precision,
        rules: GameRules,
    ) -> Result<Self> {
        let (network, inputs, actions, hidden_size, value_hidden_size, value_head) = match policy {
            PortablePolicy::Mlp { policy, value } => {
                let c = policy.config();
                let value_hidden = value
                    .as_ref()
                    .and_then(|v| v.hidden.as_ref().map(|l| l.weight.dims()[1]));
                let head = match (value, value_hidden) {
                    (None, _) => ValueHead::None,
                    (Some(_), None) => ValueHead::Shared,
                    (Some(_), Some(_)) => ValueHead::Own,
                };
                (
                    Network::Mlp,
                    c.input_size,
                    c.num_actions,
                    c.hidden_size,
                    value_hidden,
                    head,
                )
            }
            PortablePolicy::Conv(network) => {
                let c = network.config();
                let inputs = c.frames * c.side * c.side;
                // Its `critic` reads the hidden units the actor reads.
                let head = ValueHead::Shared;
                (
                    Network::Conv,
                    inputs,
                    c.num_actions,
                    c.hidden_size,
                    None,
                    head,
                )
            }
        };
        let observation = observation_for(inputs)?;
        let action_set = action_set_for(actions)?;
        let mut config = Self {
            format: FORMAT.into(),
            format_version: 1,
            network,
            observation,
            observation_shape: observation_shape(observation),
            action_set,
            actions: action_set
                .ale_actions()
                .iter()
                .map(|&id| ale_action_name(id).to_string())
                .collect(),
            ale_actions: action_set.ale_actions().to_vec(),
            hidden_size,
            value_head,
            value_hidden_size,
            precision,
            rules,
            tensors: TensorShapes::new(),
        };
        config.tensors = config.tensor_shapes()?;
        Ok(config)
    }

    /// Reads an exported `config.json`, refusing any other file with the reason.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("could not read {}", path.display()))?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{} is not JSON", path.display()))?;
        if value.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
            bail!(
                "{} is not an exported policy's config (its \"format\" is not \"{FORMAT}\"): \
                 give the config.json that `export` wrote, or write one like it (see \
                 docs/exporting.md)",
                path.display()
            );
        }
        let config: Self = serde_json::from_value(value)
            .with_context(|| format!("{} is not a valid exported config", path.display()))?;
        config.validate(path)?;
        Ok(config)
    }

    /// Whether `path` holds an exported config (rather than a run's).
    pub fn is_portable(path: &Path) -> bool {
        std::fs::read_to_string(path)
            .ok()
            .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
            .is_some_and(|v| v.get("format").and_then(|f| f.as_str()) == Some(FORMAT))
    }

    fn validate(&self, path: &Path) -> Result<()> {
        let problem = |what: String| anyhow::anyhow!("{}: {what}", path.display());
        if self.format_version != 1 {
            return Err(problem(format!(
                "format_version {} is not one this program reads (1)",
                self.format_version
            )));
        }
        if self.ale_actions != self.action_set.ale_actions() {
            return Err(problem(format!(
                "ale_actions {:?} are not those of the action set {:?} ({:?})",
                self.ale_actions,
                self.action_set,
                self.action_set.ale_actions()
            )));
        }
        if (self.network == Network::Conv) != (self.observation == ObservationKind::Atari) {
            return Err(problem(
                "the conv network takes the atari observation, and only it".into(),
            ));
        }
        if self.value_head == ValueHead::Own && self.value_hidden_size.is_none() {
            return Err(problem("value_head \"own\" needs value_hidden_size".into()));
        }
        if let Some(rule) = self.rules.problems().first() {
            return Err(problem(format!("rules: {rule}")));
        }
        let shapes = self.tensor_shapes()?;
        if shapes != self.tensors {
            return Err(problem(format!(
                "its \"tensors\" are not those its sizes give: {}",
                describe(&shapes)
            )));
        }
        Ok(())
    }

    pub(super) fn actor_critic(&self) -> ActorCriticConfig {
        let policy = PolicyConfig::new()
            .with_input_size(self.observation.size())
            .with_hidden_size(self.hidden_size)
            .with_num_actions(self.ale_actions.len());
        ActorCriticConfig::new(policy).with_value_hidden_size(match self.value_head {
            ValueHead::Own => self.value_hidden_size,
            _ => None,
        })
    }

    pub(super) fn conv(&self) -> ConvPolicyConfig {
        ConvPolicyConfig::new()
            .with_frames(ATARI_FRAMES)
            .with_side(ATARI_SIDE)
            .with_hidden_size(self.hidden_size)
            .with_num_actions(self.ale_actions.len())
    }

    /// The tensors a network of these sizes has.
    fn tensor_shapes(&self) -> Result<TensorShapes> {
        Ok(match self.network {
            Network::Mlp => {
                let config = self.actor_critic();
                config.validate()?;
                portable::policy_shapes(&config, self.value_head != ValueHead::None)
            }
            Network::Conv => {
                let config = self.conv();
                config.validate()?;
                portable::conv_shapes(&config)
            }
        })
    }
}

pub(super) fn describe(shapes: &TensorShapes) -> String {
    shapes
        .iter()
        .map(|(name, shape)| format!("{name} {shape:?}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn observation_shape(kind: ObservationKind) -> Vec<usize> {
    match kind {
        ObservationKind::Atari => vec![ATARI_FRAMES, ATARI_SIDE, ATARI_SIDE],
        other => vec![other.size()],
    }
}

/// ALE's name of one of Pong's actions.
fn ale_action_name(id: i32) -> &'static str {
    match id {
        0 => "NOOP",
        1 => "FIRE",
        2 => "UP",
        3 => "RIGHT",
        4 => "LEFT",
        11 => "RIGHTFIRE",
        12 => "LEFTFIRE",
        _ => "OTHER",
    }
}
