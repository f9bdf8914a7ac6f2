//! The hyperparameters of one agent, as a serialisable Burn config.

use burn::config::Config;
use serde::{Deserialize, Serialize};

/// The baseline subtracted from the reward-to-go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Baseline {
    /// b = 0 (the paper's agents 1 and 2).
    #[default]
    None,
    /// b = the mean over the trajectory of R_t (agents 3 and 4).
    Mean,
}

/// What the policy sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ObservationKind {
    /// The current preprocessed frame (the paper).
    #[default]
    Frame,
    /// The change since the previous frame, which shows the ball's motion.
    Difference,
}

/// The optimizer of the update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// Adam, betas 0.9 / 0.999, eps 1e-8 (the paper).
    #[default]
    Adam,
    /// RMSProp, decay 0.99, eps 1e-8 (Karpathy's pg-pong).
    Rmsprop,
}

/// Everything that defines a training run of one agent. The defaults are the paper's.
#[derive(Config, Debug, PartialEq)]
pub struct TrainingConfig {
    /// Episodes to train for; one update per episode.
    #[config(default = 20000)]
    pub episodes: u64,
    /// Discount factor of the reward-to-go.
    #[config(default = 0.99)]
    pub gamma: f64,
    /// Adam's learning rate (betas 0.9 / 0.999, eps 1e-8, as the paper).
    #[config(default = 1e-4)]
    pub learning_rate: f64,
    /// Hidden units of the policy.
    #[config(default = 200)]
    pub hidden_size: usize,
    /// Steps after which an episode is cut off; none plays whole games.
    #[config(default = "None")]
    pub max_steps: Option<u64>,
    #[config(default = "Baseline::None")]
    pub baseline: Baseline,
    /// Seed of the network's initialisation, the action sampling and the emulator.
    #[config(default = 0)]
    pub seed: u64,
    /// Episodes between checkpoints (one is also written at the end).
    #[config(default = 100)]
    pub checkpoint_every: u64,
    /// Emulator frames per step.
    #[config(default = 4)]
    pub frameskip: u32,
    /// Probability that the emulator repeats the previous action on a frame.
    #[config(default = 0.25)]
    pub sticky_action_probability: f32,
    /// Trajectories sampled (on as many emulators and threads) for each update; 1 is the paper.
    #[config(default = 1)]
    pub trajectories_per_update: usize,
    #[config(default = "ObservationKind::Frame")]
    pub observation: ObservationKind,
    /// Scale the advantages of each update to zero mean and unit variance.
    #[config(default = false)]
    pub normalize_advantages: bool,
    /// Restart the reward-to-go at each point scored: a point ends the credit of the rally.
    #[config(default = false)]
    pub restart_return_at_point: bool,
    #[config(default = "OptimizerKind::Adam")]
    pub optimizer: OptimizerKind,
    /// Scale the update's gradient down to this L2 norm when it is longer.
    #[config(default = "None")]
    pub max_grad_norm: Option<f64>,
    /// Evaluate the policy every this many episodes (greedy and sampled), into evaluations.csv.
    #[config(default = "None")]
    pub eval_every: Option<u64>,
    /// Games of each such evaluation.
    #[config(default = 10)]
    pub eval_games: u64,
}

/// Adam's settings, the paper's (PyTorch's defaults).
pub const ADAM_BETAS: (f32, f32) = (0.9, 0.999);
pub const ADAM_EPSILON: f32 = 1e-8;
/// RMSProp's decay of its mean square (Karpathy's pg-pong).
pub const RMSPROP_DECAY: f32 = 0.99;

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

    /// Every problem with the hyperparameters, each naming the field and what it accepts.
    pub fn problems(&self) -> Vec<String> {
        let mut problems = Vec::new();
        let mut check = |ok: bool, message: String| {
            if !ok {
                problems.push(message);
            }
        };
        check(
            self.episodes >= 1,
            format!("episodes = {}: must be at least 1", self.episodes),
        );
        check(
            (0.0..=1.0).contains(&self.gamma),
            format!("gamma = {}: must be within [0, 1]", self.gamma),
        );
        check(
            self.learning_rate > 0.0 && self.learning_rate.is_finite(),
            format!(
                "learning_rate = {}: must be a positive number",
                self.learning_rate
            ),
        );
        check(
            self.hidden_size >= 1,
            "hidden_size = 0: must be at least 1".into(),
        );
        check(
            self.max_steps != Some(0),
            "max_steps = 0: must be at least 1 (leave it out for whole games)".into(),
        );
        check(
            self.checkpoint_every >= 1,
            "checkpoint_every = 0: must be at least 1".into(),
        );
        check(
            self.frameskip >= 1,
            "frameskip = 0: must be at least 1".into(),
        );
        check(
            (0.0..=1.0).contains(&self.sticky_action_probability),
            format!(
                "sticky_action_probability = {}: must be within [0, 1]",
                self.sticky_action_probability
            ),
        );
        check(
            (1..=64).contains(&self.trajectories_per_update),
            format!(
                "trajectories_per_update = {}: must be within 1..=64",
                self.trajectories_per_update
            ),
        );
        check(
            self.max_grad_norm.is_none_or(|n| n > 0.0 && n.is_finite()),
            "max_grad_norm: must be a positive number (leave it out for no clipping)".into(),
        );
        check(
            self.eval_every != Some(0),
            "eval_every = 0: must be at least 1 (leave it out for no evaluation)".into(),
        );
        check(
            self.eval_games >= 1,
            "eval_games = 0: must be at least 1".into(),
        );
        problems
    }

    /// The Pong environment this config trains in.
    pub fn pong(&self) -> pong_env::PongConfig {
        pong_env::PongConfig {
            frameskip: self.frameskip,
            sticky_action_probability: self.sticky_action_probability,
            seed: self.seed,
            max_steps: self.max_steps,
            observation: match self.observation {
                ObservationKind::Frame => pong_env::ObservationKind::Frame,
                ObservationKind::Difference => pong_env::ObservationKind::Difference,
            },
            ..pong_env::PongConfig::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_saved_by_an_older_version_reads_with_defaults_for_new_fields() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.json");
        std::fs::write(
            &path,
            r#"{"episodes": 7, "gamma": 0.5, "baseline": "mean", "max_steps": 1000}"#,
        )
        .unwrap();
        let config = TrainingConfig::read(&path).unwrap();
        let expected = TrainingConfig::new()
            .with_episodes(7)
            .with_gamma(0.5)
            .with_baseline(Baseline::Mean)
            .with_max_steps(Some(1000));
        assert_eq!(config, expected);
        std::fs::write(&path, r#"{"episodes": "many"}"#).unwrap();
        assert!(TrainingConfig::read(&path).is_err());
    }
}
