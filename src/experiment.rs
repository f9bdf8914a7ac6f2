//! Experiment files: which agents to train, with which hyperparameters.
//!
//! ```toml
//! description = "Experiment 1: the step cap"
//! [[agents]]
//! name = "agent1"
//! max_steps = 1000
//! ```
//! Every field of an agent but `name` is optional and defaults to the paper's value.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;

use crate::config::{Baseline, ObservationKind, OptimizerKind, TrainingConfig};

/// The experiment files shipped with the program (the same files as in `experiments/`).
const BUILT_IN: &[(&str, &str)] = &[
    ("exp1", include_str!("../experiments/exp1.toml")),
    ("exp2", include_str!("../experiments/exp2.toml")),
    ("agent4", include_str!("../experiments/agent4.toml")),
    ("fast", include_str!("../experiments/fast.toml")),
    (
        "fast-variants",
        include_str!("../experiments/fast-variants.toml"),
    ),
];

/// An experiment file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentFile {
    #[serde(default)]
    pub description: String,
    pub agents: Vec<AgentSpec>,
}

/// One agent of an experiment file; unset fields take the paper's defaults.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    pub name: String,
    pub episodes: Option<u64>,
    pub gamma: Option<f64>,
    pub learning_rate: Option<f64>,
    pub hidden_size: Option<usize>,
    pub max_steps: Option<u64>,
    pub baseline: Option<Baseline>,
    pub seed: Option<u64>,
    pub checkpoint_every: Option<u64>,
    pub frameskip: Option<u32>,
    pub sticky_action_probability: Option<f32>,
    pub trajectories_per_update: Option<usize>,
    pub observation: Option<ObservationKind>,
    pub normalize_advantages: Option<bool>,
    pub restart_return_at_point: Option<bool>,
    pub optimizer: Option<OptimizerKind>,
    pub max_grad_norm: Option<f64>,
    pub eval_every: Option<u64>,
    pub eval_games: Option<u64>,
}

impl AgentSpec {
    /// The paper's defaults (agent 4's: whole games, no baseline unless set).
    pub fn default_config() -> TrainingConfig {
        TrainingConfig::new()
    }

    /// The full config of this agent.
    pub fn resolve(&self) -> TrainingConfig {
        let d = TrainingConfig::new();
        TrainingConfig {
            episodes: self.episodes.unwrap_or(d.episodes),
            gamma: self.gamma.unwrap_or(d.gamma),
            learning_rate: self.learning_rate.unwrap_or(d.learning_rate),
            hidden_size: self.hidden_size.unwrap_or(d.hidden_size),
            max_steps: self.max_steps.or(d.max_steps),
            baseline: self.baseline.unwrap_or(d.baseline),
            seed: self.seed.unwrap_or(d.seed),
            checkpoint_every: self.checkpoint_every.unwrap_or(d.checkpoint_every),
            frameskip: self.frameskip.unwrap_or(d.frameskip),
            sticky_action_probability: self
                .sticky_action_probability
                .unwrap_or(d.sticky_action_probability),
            trajectories_per_update: self
                .trajectories_per_update
                .unwrap_or(d.trajectories_per_update),
            observation: self.observation.unwrap_or(d.observation),
            normalize_advantages: self.normalize_advantages.unwrap_or(d.normalize_advantages),
            restart_return_at_point: self
                .restart_return_at_point
                .unwrap_or(d.restart_return_at_point),
            optimizer: self.optimizer.unwrap_or(d.optimizer),
            max_grad_norm: self.max_grad_norm.or(d.max_grad_norm),
            eval_every: self.eval_every.or(d.eval_every),
            eval_games: self.eval_games.unwrap_or(d.eval_games),
        }
    }
}

/// A loaded experiment: its name, where it came from, and its agents' resolved configs.
#[derive(Debug, Clone)]
pub struct Experiment {
    pub name: String,
    pub source: String,
    pub description: String,
    pub agents: Vec<(String, TrainingConfig)>,
}

/// Names of the experiments available: the files in `experiments/` and the built-in ones.
pub fn available(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = BUILT_IN.iter().map(|(n, _)| n.to_string()).collect();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.extension().is_some_and(|e| e == "toml") {
            if let Some(stem) = path.file_stem().and_then(|s| s.to_str()) {
                names.push(stem.to_string());
            }
        }
    }
    names.sort();
    names.dedup();
    names
}

/// Finds experiment `name`: a path to a TOML file, `dir/NAME.toml`, or a built-in experiment.
pub fn load(name: &str, dir: &Path) -> Result<Experiment> {
    let as_path = PathBuf::from(name);
    let in_dir = dir.join(format!("{name}.toml"));
    let (stem, source, text) = if as_path.extension().is_some_and(|e| e == "toml") {
        let text = std::fs::read_to_string(&as_path)
            .with_context(|| format!("could not read the experiment file {name}"))?;
        let stem = as_path.file_stem().and_then(|s| s.to_str()).unwrap_or(name);
        (stem.to_string(), name.to_string(), text)
    } else if in_dir.is_file() {
        let text = std::fs::read_to_string(&in_dir)
            .with_context(|| format!("could not read the experiment file {}", in_dir.display()))?;
        (name.to_string(), in_dir.display().to_string(), text)
    } else if let Some((_, text)) = BUILT_IN.iter().find(|(n, _)| *n == name) {
        (
            name.to_string(),
            format!("built-in {name}"),
            text.to_string(),
        )
    } else {
        bail!(
            "no experiment named '{name}'; available: {} (or give the path of a .toml file)",
            available(dir).join(", ")
        );
    };
    parse(&stem, &source, &text)
}

/// Parses and checks an experiment file's text; errors name `source`, the line and the field.
pub fn parse(name: &str, source: &str, text: &str) -> Result<Experiment> {
    let file: ExperimentFile =
        toml::from_str(text).map_err(|e| anyhow::anyhow!("{source}: {e}"))?;
    if file.agents.is_empty() {
        bail!("{source}: the experiment lists no agents; add an [[agents]] table with a name");
    }
    let mut agents: Vec<(String, TrainingConfig)> = Vec::new();
    let mut problems = Vec::new();
    for spec in &file.agents {
        let valid_name = !spec.name.is_empty()
            && spec
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !valid_name {
            problems.push(format!(
                "agent name '{}': use letters, digits, '-' and '_' only (it names a folder)",
                spec.name
            ));
        }
        if agents.iter().any(|(n, _)| *n == spec.name) {
            problems.push(format!("agent name '{}' is used twice", spec.name));
        }
        let config = spec.resolve();
        problems.extend(
            config
                .problems()
                .into_iter()
                .map(|p| format!("agent '{}': {p}", spec.name)),
        );
        agents.push((spec.name.clone(), config));
    }
    if !problems.is_empty() {
        bail!("{source}:\n  {}", problems.join("\n  "));
    }
    Ok(Experiment {
        name: name.to_string(),
        source: source.to_string(),
        description: file.description,
        agents,
    })
}
