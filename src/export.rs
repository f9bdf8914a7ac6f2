//! Trained agents that travel: a model as a folder in the Hugging Face layout
//! (`model.safetensors` under PyTorch's names, `config.json`, a model card `README.md`,
//! `replay.gif`), and such a folder, or a PyTorch state dict with its `config.json`, read
//! back as a policy this program evaluates, records and reports like its own.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use model::portable::Precision;
use pong_env::{GameRules, Protocol};

use crate::config::TrainingConfig;
use crate::eval::Evaluation;
use crate::files::write_atomically;
use crate::run_dir::{Finished, CONFIG_FILE, FINISHED_FILE};

mod card;
mod config;
mod policy;

use config::describe;
pub use config::{PortableConfig, ValueHead};
pub use policy::PortablePolicy;

/// The weights of an exported folder.
pub const SAFETENSORS_FILE: &str = "model.safetensors";
/// What an exported `config.json` says it is, which tells it from a run's `config.json`.
pub const FORMAT: &str = "pixel-perfect-policy";
/// The value head's record beside an actor-critic run's `model.mpk`.
pub const VALUE_FILE: &str = "value.mpk";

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
        let config = policy::run_config(model)?;
        let folder = crate::eval::model_folder(model);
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
    let card = card::model_card(&config, &evaluations, &provenance, model);
    write_atomically(&out.join("README.md"), card.as_bytes())?;
    Ok(Exported {
        config,
        evaluations,
        safetensors_bytes: bytes.len() as u64,
    })
}

/// Writes the model at `model` as a run's model in `out` (`model.mpk` with its `model.json`,
/// and `value.mpk` for a value head), its weights at `precision`: what `eval`, `record` and
/// `report` read as any run's model, half the size in 16-bit floats. Returns the record's size.
pub fn export_record(model: &Path, out: &Path, precision: Precision) -> Result<u64> {
    let policy = PortablePolicy::load_record(model)?;
    std::fs::create_dir_all(out).with_context(|| format!("could not create {}", out.display()))?;
    policy.save_record(out, precision)?;
    Ok(std::fs::metadata(out.join("model.mpk"))?.len())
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
    policy.save_record(out, Precision::F32)?;
    let mut provenance = BTreeMap::new();
    provenance.insert("imported_from", weights.display().to_string());
    provenance.insert("config", config_path.display().to_string());
    write_atomically(
        &out.join("imported.json"),
        (serde_json::to_string_pretty(&provenance)? + "\n").as_bytes(),
    )?;
    Ok(config)
}
