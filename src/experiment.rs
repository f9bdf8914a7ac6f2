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

use std::sync::LazyLock;

use anyhow::{bail, Context, Result};
use serde::de::{DeserializeSeed, Deserializer, Error as _, MapAccess, Visitor};
use serde::Deserialize;

use crate::config::{resolve, Settings, TrainingConfig};

/// The experiment files shipped with the program (the same files as in `experiments/`).
const BUILT_IN: &[(&str, &str)] = &[
    ("exp1", include_str!("../experiments/exp1.toml")),
    ("exp2", include_str!("../experiments/exp2.toml")),
    ("agent4", include_str!("../experiments/agent4.toml")),
    ("fast", include_str!("../experiments/fast.toml")),
    ("ppo", include_str!("../experiments/ppo.toml")),
    ("ppo-conv", include_str!("../experiments/ppo-conv.toml")),
    ("ppo-v4", include_str!("../experiments/ppo-v4.toml")),
    ("ppo-v4-5m", include_str!("../experiments/ppo-v4-5m.toml")),
    ("fast-v4", include_str!("../experiments/fast-v4.toml")),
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

/// One agent of an experiment file: its name and the settings it gives; the others keep the
/// paper's defaults.
#[derive(Debug, Clone)]
pub struct AgentSpec {
    pub name: String,
    pub settings: Settings,
}

/// `name` and the config's fields, in the order an unknown field's error lists them.
static AGENT_FIELDS: LazyLock<Vec<&'static str>> = LazyLock::new(|| {
    std::iter::once("name")
        .chain(Settings::FIELDS.iter().copied())
        .collect()
});

impl<'de> Deserialize<'de> for AgentSpec {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_map(AgentVisitor)
    }
}

struct AgentVisitor;

impl<'de> Visitor<'de> for AgentVisitor {
    type Value = AgentSpec;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("an agent: a table with a name and hyperparameters")
    }

    fn visit_map<M: MapAccess<'de>>(self, mut map: M) -> Result<AgentSpec, M::Error> {
        let mut name = None;
        let mut settings = Settings::default();
        // The key is checked as it is read, so that an unknown one is reported at its line.
        while let Some(key) = map.next_key_seed(KnownField)? {
            if key == "name" {
                name = Some(map.next_value()?);
            } else if !settings.read_field(key, &mut map)? {
                return Err(M::Error::unknown_field(key, &AGENT_FIELDS));
            }
        }
        let name = name.ok_or_else(|| M::Error::missing_field("name"))?;
        Ok(AgentSpec { name, settings })
    }
}

/// A key of an agent's table that must be one of [`AGENT_FIELDS`].
struct KnownField;

impl<'de> DeserializeSeed<'de> for KnownField {
    type Value = &'static str;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Self::Value, D::Error> {
        deserializer.deserialize_identifier(self)
    }
}

impl<'de> Visitor<'de> for KnownField {
    type Value = &'static str;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a field name")
    }

    fn visit_str<E: serde::de::Error>(self, key: &str) -> Result<&'static str, E> {
        AGENT_FIELDS
            .iter()
            .find(|f| **f == key)
            .copied()
            .ok_or_else(|| E::unknown_field(key, &AGENT_FIELDS))
    }
}

/// A loaded experiment: its name, where it came from, and its agents.
#[derive(Debug, Clone)]
pub struct Experiment {
    pub name: String,
    pub source: String,
    pub description: String,
    pub agents: Vec<AgentSpec>,
}

impl Experiment {
    /// The names of its agents.
    pub fn agent_names(&self) -> Vec<&str> {
        self.agents.iter().map(|a| a.name.as_str()).collect()
    }

    /// The configs of the agents named in `select` (all of them when it is empty), each the
    /// paper's defaults with the agent's settings and then `overrides` on top, checked.
    pub fn configs(
        &self,
        select: &[String],
        overrides: &Settings,
    ) -> Result<Vec<(String, TrainingConfig)>> {
        for wanted in select {
            if !self.agents.iter().any(|a| &a.name == wanted) {
                bail!(
                    "{} has no agent '{wanted}'; its agents: {}",
                    self.source,
                    self.agent_names().join(", ")
                );
            }
        }
        let mut configs = Vec::new();
        let mut problems = Vec::new();
        for agent in &self.agents {
            if !select.is_empty() && !select.contains(&agent.name) {
                continue;
            }
            match resolve(&[&agent.settings, overrides]) {
                Ok(config) => configs.push((agent.name.clone(), config)),
                Err(e) => problems.extend(
                    e.0.into_iter()
                        .map(|p| format!("agent '{}': {p}", agent.name)),
                ),
            }
        }
        if !problems.is_empty() {
            bail!("{}:\n  {}", self.source, problems.join("\n  "));
        }
        Ok(configs)
    }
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

/// Parses an experiment file's text and checks its agents' names; errors name `source`, the
/// line and the field. Values are checked when the agents' configs are resolved
/// ([`Experiment::configs`]).
pub fn parse(name: &str, source: &str, text: &str) -> Result<Experiment> {
    let file: ExperimentFile = toml::from_str(text).with_context(|| source.to_string())?;
    if file.agents.is_empty() {
        bail!("{source}: the experiment lists no agents; add an [[agents]] table with a name");
    }
    let mut problems = Vec::new();
    for (i, agent) in file.agents.iter().enumerate() {
        let valid_name = !agent.name.is_empty()
            && agent
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !valid_name {
            problems.push(format!(
                "agent name '{}': use letters, digits, '-' and '_' only (it names a folder)",
                agent.name
            ));
        }
        if file.agents[..i].iter().any(|a| a.name == agent.name) {
            problems.push(format!("agent name '{}' is used twice", agent.name));
        }
    }
    if !problems.is_empty() {
        bail!("{source}:\n  {}", problems.join("\n  "));
    }
    Ok(Experiment {
        name: name.to_string(),
        source: source.to_string(),
        description: file.description,
        agents: file.agents,
    })
}
