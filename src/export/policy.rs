//! A policy as Burn modules, read from a run's records or from a state dict.

use std::path::{Path, PathBuf};

use anyhow::Result;
use model::portable::{self, Precision};
use model::{ActorCriticConfig, ConvPolicy, Policy, Value};

use super::{PortableConfig, ValueHead, VALUE_FILE};
use crate::backend::{self, Compute};
use crate::config::{Network, TrainingConfig};

/// A policy as Burn modules, with the value head of an actor-critic run.
// A command makes one or two of these; their size does not matter.
#[allow(clippy::large_enum_variant)]
pub enum PortablePolicy {
    Mlp {
        policy: Policy<Compute>,
        value: Option<Value<Compute>>,
    },
    /// Boxed: a Burn module is kilobytes of parameter handles.
    Conv(Box<ConvPolicy<Compute>>),
}

impl PortablePolicy {
    /// The model a run saved at `path` (a record, or a folder holding `model.mpk`), with the
    /// value head (`value.mpk`) of an A2C or PPO run beside it.
    pub fn load_record(path: &Path) -> Result<Self> {
        let device = backend::device();
        let stem = model::record_stem(path);
        let conv = std::fs::read_to_string(stem.with_extension("json"))
            .is_ok_and(|text| text.contains("\"side\""));
        if conv {
            return Ok(Self::Conv(Box::new(ConvPolicy::load(path, &device)?)));
        }
        let policy = Policy::<Compute>::load(path, &device)?;
        let value_path = value_beside(&stem.with_extension("mpk"), &policy);
        let value = match (value_path, run_config(path)?) {
            (Some(value_path), Some(config)) => {
                let sizes = ActorCriticConfig::new(policy.config())
                    .with_value_hidden_size(config.value_hidden());
                let like = sizes.init::<Compute>(0, &device).value;
                Some(Value::load_like(like, &value_path, &device)?)
            }
            _ => None,
        };
        Ok(Self::Mlp { policy, value })
    }

    /// The policy in the state dict at `path` (safetensors or PyTorch's `.pt`), of the network
    /// `config` describes.
    pub fn load_state_dict(path: &Path, config: &PortableConfig) -> Result<Self> {
        let device = backend::device();
        Ok(match config.network {
            Network::Mlp => {
                let with_value = config.value_head != ValueHead::None;
                let (policy, value) = portable::policy_from_file::<Compute>(
                    path,
                    &config.actor_critic(),
                    with_value,
                    &device,
                )?;
                Self::Mlp { policy, value }
            }
            Network::Conv => Self::Conv(Box::new(portable::conv_from_file::<Compute>(
                path,
                &config.conv(),
                &device,
            )?)),
        })
    }

    pub(super) fn safetensors(&self, precision: Precision) -> Result<Vec<u8>> {
        Ok(match self {
            Self::Mlp { policy, value } => {
                portable::policy_to_safetensors(policy, value.as_ref(), precision)?
            }
            Self::Conv(network) => portable::conv_to_safetensors(network, precision)?,
        })
    }

    /// Saves it as a run's model (`model.mpk`, and `value.mpk` for a value head) in `dir`,
    /// its weights stored at `precision`.
    pub fn save_record(&self, dir: &Path, precision: Precision) -> Result<()> {
        match self {
            Self::Mlp { policy, value } => {
                policy.save_as(&dir.join("model"), precision)?;
                if let Some(value) = value {
                    value.save_as(&dir.join(VALUE_FILE), precision)?;
                }
            }
            Self::Conv(network) => {
                network.save_as(&dir.join("model"), precision)?;
            }
        }
        Ok(())
    }
}

/// The value head saved with the policy `record`: `value.mpk` beside it (a checkpoint's), or
/// that of the run's checkpoint whose policy is this one (a run's final model is saved as
/// `model.mpk` alone, and its last checkpoint holds the same policy with its value head).
fn value_beside(record: &Path, policy: &Policy<Compute>) -> Option<PathBuf> {
    let folder = record.parent()?;
    let beside = folder.join(VALUE_FILE);
    if beside.is_file() {
        return Some(beside);
    }
    // Compared as weights: a record's bytes hold parameter ids, which differ between saves.
    let same = |dir: &Path| {
        let device = backend::device();
        Policy::<Compute>::load_with_config(&dir.join("model.mpk"), &policy.config(), &device)
            .is_ok_and(|saved| {
                let layers = |p: &Policy<Compute>| {
                    [&p.hidden, &p.output].map(|l| {
                        let bias = l.bias.as_ref().map(|b| b.val().into_data());
                        (l.weight.val().into_data(), bias)
                    })
                };
                layers(&saved) == layers(policy)
            })
    };
    let checkpoints = std::fs::read_dir(folder.join(crate::run_dir::CHECKPOINTS_DIR)).ok()?;
    let mut dirs: Vec<PathBuf> = checkpoints
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|dir| dir.join(VALUE_FILE).is_file())
        .collect();
    // The latest first: a run's final model is its last checkpoint's.
    dirs.sort();
    dirs.into_iter()
        .rev()
        .find(|dir| same(dir))
        .map(|dir| dir.join(VALUE_FILE))
}

/// The training config of the run that saved the model at `path`, if it can be found.
pub(super) fn run_config(path: &Path) -> Result<Option<TrainingConfig>> {
    match crate::eval::config_beside(path) {
        Some(config) if !PortableConfig::is_portable(&config) => {
            TrainingConfig::read(&config).map(Some)
        }
        _ => Ok(None),
    }
}
