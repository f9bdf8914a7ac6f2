//! Trained agents that travel: a model as a folder in the Hugging Face layout
//! (`model.safetensors` under PyTorch's names, `config.json`, a model card `README.md`,
//! `replay.gif`), and such a folder, or a PyTorch state dict with its `config.json`, read
//! back as a policy this program evaluates, records and reports like its own.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use model::portable::{self, Precision, TensorShapes};
use model::{ActorCriticConfig, ConvPolicy, ConvPolicyConfig, Policy, PolicyConfig, Value};
use pong_env::atari::{ATARI_FRAMES, ATARI_SIDE};
use pong_env::{ActionSet, GameRules, ObservationKind, Protocol};
use serde::{Deserialize, Serialize};

use crate::backend::{self, Compute};
use crate::config::{Network, TrainingConfig};
use crate::eval::{action_set_for, observation_for, Evaluation};
use crate::files::write_atomically;
use crate::run_dir::{Finished, CONFIG_FILE, FINISHED_FILE};

/// The weights of an exported folder.
pub const SAFETENSORS_FILE: &str = "model.safetensors";
/// What an exported `config.json` says it is, which tells it from a run's `config.json`.
pub const FORMAT: &str = "pixel-perfect-policy";
/// The value head's record beside an actor-critic run's `model.mpk`.
pub const VALUE_FILE: &str = "value.mpk";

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
    fn new(policy: &PortablePolicy, precision: Precision, rules: GameRules) -> Result<Self> {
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
                (
                    Network::Conv,
                    inputs,
                    c.num_actions,
                    c.hidden_size,
                    None,
                    ValueHead::Own,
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
            value_head: if network == Network::Conv {
                ValueHead::Shared
            } else {
                value_head
            },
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

    fn actor_critic(&self) -> ActorCriticConfig {
        let policy = PolicyConfig::new()
            .with_input_size(self.observation.size())
            .with_hidden_size(self.hidden_size)
            .with_num_actions(self.ale_actions.len());
        ActorCriticConfig::new(policy).with_value_hidden_size(match self.value_head {
            ValueHead::Own => self.value_hidden_size,
            _ => None,
        })
    }

    fn conv(&self) -> ConvPolicyConfig {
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

fn describe(shapes: &TensorShapes) -> String {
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

    fn safetensors(&self, precision: Precision) -> Result<Vec<u8>> {
        Ok(match self {
            Self::Mlp { policy, value } => {
                portable::policy_to_safetensors(policy, value.as_ref(), precision)?
            }
            Self::Conv(network) => portable::conv_to_safetensors(network, precision)?,
        })
    }

    /// Saves it as a run's model (`model.mpk`, and `value.mpk` for a value head) in `dir`.
    pub fn save_record(&self, dir: &Path) -> Result<()> {
        match self {
            Self::Mlp { policy, value } => {
                policy.save(&dir.join("model"))?;
                if let Some(value) = value {
                    value.save(&dir.join(VALUE_FILE))?;
                }
            }
            Self::Conv(network) => {
                network.save(&dir.join("model"))?;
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
fn run_config(path: &Path) -> Result<Option<TrainingConfig>> {
    let folder = if path.is_dir() {
        path
    } else {
        path.parent().unwrap_or(Path::new("."))
    };
    for candidate in [
        folder.join(CONFIG_FILE),
        folder.join("../..").join(CONFIG_FILE),
    ] {
        if candidate.is_file() && !PortableConfig::is_portable(&candidate) {
            return TrainingConfig::read(&candidate).map(Some);
        }
    }
    Ok(None)
}

/// Where an exported policy's weights and config are, given a path a user names: an
/// exported folder, or a state dict file (its `config.json` beside it unless `config` is
/// given). `None` when the path is neither (a run's Burn record).
pub fn portable_files(path: &Path, config: Option<&Path>) -> Option<(PathBuf, PathBuf)> {
    let weights = if path.is_dir() {
        let weights = path.join(SAFETENSORS_FILE);
        if !weights.is_file() || path.join("model.mpk").is_file() {
            return None;
        }
        weights
    } else if path
        .extension()
        .is_some_and(|e| e == "safetensors" || e == "pt" || e == "pth")
    {
        path.to_path_buf()
    } else {
        return None;
    };
    let config = config
        .map(Path::to_path_buf)
        .unwrap_or_else(|| weights.parent().unwrap_or(Path::new(".")).join(CONFIG_FILE));
    Some((weights, config))
}

/// What training the exported model had, from its run's files.
#[derive(Debug, Clone, PartialEq)]
pub struct Provenance {
    pub config: Option<TrainingConfig>,
    pub finished: Option<Finished>,
}

impl Provenance {
    fn of(model: &Path) -> Result<Self> {
        let config = run_config(model)?;
        let folder = if model.is_dir() {
            model.to_path_buf()
        } else {
            model.parent().unwrap_or(Path::new(".")).to_path_buf()
        };
        let finished = std::fs::read_to_string(folder.join(FINISHED_FILE))
            .ok()
            .and_then(|text| serde_json::from_str(&text).ok())
            .or_else(|| {
                // A run stopped before its length (--max-minutes): where its log ends.
                let rows = crate::metrics::read_metrics(&folder.join(crate::run_dir::METRICS_FILE));
                rows.ok()?.last().map(|row| Finished {
                    episodes: row.episode,
                    total_frames: row.total_frames,
                    updates: 0,
                    elapsed_s: row.wall_clock_s,
                })
            });
        Ok(Self { config, finished })
    }
}

/// What `export` wrote.
pub struct Exported {
    pub config: PortableConfig,
    /// The model card's evaluations: under `config.rules` first, then each other protocol.
    pub evaluations: Vec<(GameRules, Evaluation)>,
    pub safetensors_bytes: u64,
}

/// Options of `export`.
pub struct ExportOptions {
    pub precision: Precision,
    /// `config.json`'s rules, the model card's first evaluation's and the replay's.
    pub rules: GameRules,
    /// The protocols the model card scores it under besides `rules`.
    pub protocols: Vec<Protocol>,
    /// Games of the model card's evaluation.
    pub games: u64,
    pub seed: u64,
    pub threads: usize,
}

/// Writes the model at `model` as an exported folder `out`: `model.safetensors`,
/// `config.json`, the model card `README.md` (with its evaluation over `options.games` games)
/// and `replay.gif` (one game).
pub fn export(model: &Path, out: &Path, options: &ExportOptions) -> Result<Exported> {
    let policy = PortablePolicy::load_record(model)?;
    let provenance = Provenance::of(model)?;
    let config = PortableConfig::new(&policy, options.precision, options.rules)?;
    std::fs::create_dir_all(out).with_context(|| format!("could not create {}", out.display()))?;
    let bytes = policy.safetensors(options.precision)?;
    write_atomically(&out.join(SAFETENSORS_FILE), &bytes)?;
    write_atomically(
        &out.join(CONFIG_FILE),
        (serde_json::to_string_pretty(&config)? + "\n").as_bytes(),
    )?;
    // Scored as it is stored: the weights read back from the file just written.
    let stored = crate::eval::SavedPolicy::load(out)?;
    let mut scored = vec![options.rules];
    for protocol in &options.protocols {
        if !scored.contains(&protocol.rules()) {
            scored.push(protocol.rules());
        }
    }
    let mut evaluations = Vec::new();
    for rules in scored {
        let evaluation = crate::eval::evaluate(
            &stored,
            rules,
            options.games,
            options.seed,
            crate::play::ActionChoice::Sample,
            options.threads,
        )?;
        evaluations.push((rules, evaluation));
    }
    let replay = crate::video::RecordOptions {
        games: 1,
        seed: options.seed,
        choice: crate::play::ActionChoice::Sample,
        rules: options.rules,
        scale: 1,
        stride: 2,
        max_steps: 6000,
    };
    crate::video::record(&stored, &out.join(REPLAY_FILE), &replay)?;
    let card = model_card(&config, &evaluations, &provenance, model);
    write_atomically(&out.join("README.md"), card.as_bytes())?;
    Ok(Exported {
        config,
        evaluations,
        safetensors_bytes: bytes.len() as u64,
    })
}

/// The exported folder's recording of one game.
pub const REPLAY_FILE: &str = "replay.gif";

/// The rules in the field's names where they are one of its protocols.
pub fn protocol_name(rules: &GameRules) -> String {
    match Protocol::of(rules) {
        Some(protocol) => protocol.long_name().into(),
        None => rules.describe(),
    }
}

/// The model card: Hugging Face's YAML front matter (with a `model-index` of the score, as
/// Stable-Baselines3's and CleanRL's cards give it), then what the agent is and how to use it.
fn model_card(
    config: &PortableConfig,
    evaluations: &[(GameRules, Evaluation)],
    provenance: &Provenance,
    model: &Path,
) -> String {
    use std::fmt::Write;
    let algorithm = provenance
        .config
        .as_ref()
        .map(|c| format!("{:?}", c.algorithm).to_uppercase())
        .unwrap_or_else(|| "policy gradient".into());
    let mut md = String::new();
    md.push_str("---\nlibrary_name: pixel-perfect\ntags:\n- reinforcement-learning\n");
    md.push_str("- deep-reinforcement-learning\n- ALE/Pong-v5\n- PongNoFrameskip-v4\n");
    let _ = writeln!(md, "- {}", algorithm.to_lowercase());
    md.push_str("model-index:\n- name: pixel-perfect-pong\n  results:\n");
    for (rules, e) in evaluations {
        let spread = (e.mean_score_high - e.mean_score_low) / 2.0;
        // The environment's id, as the Hub's cards give it; the name says the rules.
        let id = match Protocol::of(rules) {
            Some(Protocol::V4) => "PongNoFrameskip-v4",
            _ => "ALE/Pong-v5",
        };
        let name = protocol_name(rules);
        md.push_str("  - task:\n      type: reinforcement-learning\n");
        md.push_str("      name: reinforcement-learning\n");
        let _ = writeln!(md, "    dataset:\n      name: {name}\n      type: {id}");
        let _ = writeln!(md, "    metrics:\n    - type: mean_reward");
        let _ = writeln!(md, "      value: {:.2} +/- {spread:.2}", e.mean_score);
        md.push_str("      name: mean_reward\n      verified: false\n");
        let _ = writeln!(md, "    - type: win_rate\n      value: {:.2}", e.win_rate);
        md.push_str("      name: win_rate\n      verified: false\n");
    }
    md.push_str("---\n\n");
    let _ = writeln!(
        md,
        "# {algorithm} agent for Atari Pong, trained by Pixel Perfect\n"
    );
    let _ = writeln!(
        md,
        "A {} policy (the {} observation, {:?}, {} hidden units, actions {}) trained from pixels \
         with {algorithm} by Pixel Perfect, the Rust reproduction of \"Pixel Perfect - Playing \
         Atari Pong with Policy Gradient Reinforcement Learning\".\n",
        match config.network {
            Network::Mlp => "two-layer",
            Network::Conv => "convolutional (CleanRL's `ppo_atari.py`)",
        },
        serde_json::to_value(config.observation)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
            .unwrap_or_default(),
        config.observation_shape,
        config.hidden_size,
        config.actions.join(", ")
    );
    md.push_str("## Evaluation\n\n");
    md.push_str("| rules | games | mean score (95% CI) | win rate (95% CI) |\n|---|---|---|---|\n");
    for (rules, e) in evaluations {
        let _ = writeln!(
            md,
            "| {} | {} | {:+.2} ({:+.2} to {:+.2}) | {:.0}% ({:.0}-{:.0}%) |",
            protocol_name(rules),
            e.games,
            e.mean_score,
            e.mean_score_low,
            e.mean_score_high,
            100.0 * e.win_rate,
            100.0 * e.win_rate_low,
            100.0 * e.win_rate_high,
        );
    }
    md.push_str(
        "\nWhole games with actions sampled from the policy, from the weights of \
         `model.safetensors` as stored; a game's score is points for minus points against. \
         The first row's rules are `config.json`'s.\n\n## Training\n\n",
    );
    match &provenance.config {
        Some(c) => {
            let _ = writeln!(
                md,
                "Algorithm {algorithm}, seed {}, learning rate {}, trained under {}.",
                c.seed,
                c.learning_rate,
                protocol_name(&c.rules())
            );
            if let Some(f) = &provenance.finished {
                let _ = writeln!(
                    md,
                    "{} episodes, {} emulator frames, {:.1} minutes of training.",
                    f.episodes,
                    f.total_frames,
                    f.elapsed_s / 60.0
                );
            }
            let _ = writeln!(
                md,
                "\nIts run's config (`pixel-perfect train` with it gives the same model: seeded \
                 runs are exact):\n\n```json\n{}\n```\n",
                serde_json::to_string_pretty(c).unwrap_or_default()
            );
        }
        None => {
            let _ = writeln!(
                md,
                "Exported from {}, whose run's config was not found beside it.\n",
                model.display()
            );
        }
    }
    md.push_str("## Usage\n\nWith Pixel Perfect, in this folder:\n\n```sh\n");
    md.push_str("pixel-perfect eval --model . --games 100\n");
    md.push_str("pixel-perfect record --model . --out game.gif\n```\n\n");
    md.push_str(
        "In Python (PyTorch, Gymnasium and ale-py), with the same preprocessing and rules, from \
         Pixel Perfect's repository:\n\n```sh\npython scripts/play_in_gymnasium.py --model \
         PATH/TO/THIS/FOLDER --games 100\n```\n\n",
    );
    let _ = writeln!(
        md,
        "`model.safetensors` holds {} under PyTorch's names and shapes; `config.json` gives \
         the observation, the actions (output `i` is ALE action `{:?}[i]`) and the rules \
         (docs/exporting.md in the repository).\n\n![one game](replay.gif)",
        describe(&config.tensors),
        config.ale_actions
    );
    md
}

/// Imports a state dict (safetensors or PyTorch) with its exported-style `config.json` as a
/// run directory `out` (`model.mpk`, `value.mpk` for a value head, and a run `config.json` of
/// the network, observation, actions and rules), which `eval`, `record` and `report` read like
/// any run's.
pub fn import(weights: &Path, config_path: &Path, out: &Path) -> Result<PortableConfig> {
    let config = PortableConfig::read(config_path)?;
    let policy = PortablePolicy::load_state_dict(weights, &config)?;
    std::fs::create_dir_all(out).with_context(|| format!("could not create {}", out.display()))?;
    let run = TrainingConfig {
        observation: config.observation,
        action_set: config.action_set,
        hidden_size: config.hidden_size,
        network: config.network,
        frameskip: config.rules.frameskip,
        sticky_action_probability: config.rules.sticky_action_probability,
        noop_max: config.rules.noop_max,
        value_head: match config.value_head {
            ValueHead::Own => crate::config::ValueHead::Separate,
            _ => crate::config::ValueHead::Shared,
        },
        value_hidden_size: config.value_hidden_size.unwrap_or(config.hidden_size),
        ..TrainingConfig::new()
    };
    write_atomically(
        &out.join(CONFIG_FILE),
        (serde_json::to_string_pretty(&run)? + "\n").as_bytes(),
    )?;
    policy.save_record(out)?;
    let mut provenance = BTreeMap::new();
    provenance.insert("imported_from", weights.display().to_string());
    provenance.insert("config", config_path.display().to_string());
    write_atomically(
        &out.join("imported.json"),
        (serde_json::to_string_pretty(&provenance)? + "\n").as_bytes(),
    )?;
    Ok(config)
}
