//! The checks of a config: every hyperparameter training cannot run with, each named with
//! what it accepts, so that a file or a flag is refused before anything runs.

use super::*;

/// Hyperparameters that training cannot run with, each named with what it accepts.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}", .0.join("\n  "))]
pub struct Problems(pub Vec<String>);

/// The config the paper's defaults and `layers` (each on top of the one before) give,
/// checked.
pub fn resolve(layers: &[&Settings]) -> Result<TrainingConfig, Problems> {
    let mut config = TrainingConfig::new();
    for layer in layers {
        layer.apply(&mut config);
    }
    let problems = config.problems();
    if problems.is_empty() {
        Ok(config)
    } else {
        Err(Problems(problems))
    }
}

impl TrainingConfig {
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
            (1..=MAX_HIDDEN_SIZE).contains(&self.hidden_size),
            format!(
                "hidden_size = {}: must be within 1..={MAX_HIDDEN_SIZE}",
                self.hidden_size
            ),
        );
        check(
            self.max_steps != Some(0),
            "max_steps = 0: must be at least 1 (leave it out for whole games)".into(),
        );
        check(
            self.checkpoint_every >= 1,
            "checkpoint_every = 0: must be at least 1".into(),
        );
        for problem in self.rules().problems() {
            check(false, problem.to_string());
        }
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
        check(
            self.snapshot_every_minutes
                .is_none_or(|m| m > 0.0 && m.is_finite()),
            "snapshot_every_minutes: must be a positive number of minutes (leave it out for no \
             snapshots)"
                .into(),
        );
        self.actor_critic_problems(&mut check);
        self.network_problems(&mut check);
        problems
    }

    /// The checks of the network against what it sees and how it learns.
    fn network_problems(&self, check: &mut impl FnMut(bool, String)) {
        let atari = self.observation == ObservationKind::Atari;
        match self.network {
            Network::Mlp => check(
                !atari,
                "observation = atari: those pixels are for network = conv; the paper's network \
                 sees frame or difference"
                    .into(),
            ),
            Network::Conv => {
                check(
                    atari,
                    "network = conv: it sees pixels, set observation = atari".into(),
                );
                check(
                    self.gradient == GradientPath::Autodiff,
                    "network = conv: its gradient is Burn's, set gradient = autodiff".into(),
                );
                check(
                    self.value_head == ValueHead::Shared,
                    "value_head = separate with network = conv: its value reads the shared \
                     hidden layer"
                        .into(),
                );
                check(
                    self.eval_every.is_none(),
                    "eval_every with network = conv: evaluate its snapshots with `report` or \
                     `eval` instead"
                        .into(),
                );
            }
        }
    }

    /// The checks of the settings of A2C and PPO (made whatever the algorithm, so that a file
    /// is refused as soon as it is wrong).
    fn actor_critic_problems(&self, check: &mut impl FnMut(bool, String)) {
        check(
            self.max_frames != Some(0),
            "max_frames = 0: must be at least 1 (leave it out for no limit)".into(),
        );
        check(
            (1..=MAX_ENVS).contains(&self.num_envs),
            format!(
                "num_envs = {}: must be within 1..={MAX_ENVS}",
                self.num_envs
            ),
        );
        check(
            self.rollout_steps >= 1,
            "rollout_steps = 0: must be at least 1".into(),
        );
        // A problem of several fields is named by the first of them given another value than
        // its default (the one most likely to be wrong).
        let defaults = TrainingConfig::new();
        let rollout_field = if self.num_envs != defaults.num_envs {
            "num_envs"
        } else {
            "rollout_steps"
        };
        let steps = self.num_envs.saturating_mul(self.rollout_steps);
        check(
            steps <= MAX_ROLLOUT,
            format!(
                "{rollout_field}: num_envs x rollout_steps = {} x {} must be at most \
                 {MAX_ROLLOUT} steps",
                self.num_envs, self.rollout_steps
            ),
        );
        check(
            (0.0..=1.0).contains(&self.gae_lambda),
            format!("gae_lambda = {}: must be within [0, 1]", self.gae_lambda),
        );
        check(
            (1..=1000).contains(&self.update_epochs),
            format!(
                "update_epochs = {}: must be within 1..=1000",
                self.update_epochs
            ),
        );
        let minibatches_field = if self.minibatches != defaults.minibatches {
            "minibatches"
        } else {
            rollout_field
        };
        // With no steps at all (num_envs or rollout_steps 0, refused above) the minibatches
        // have nothing to be checked against.
        check(
            steps == 0 || (self.minibatches >= 1 && self.minibatches <= steps),
            format!(
                "{minibatches_field}: minibatches = {} must be within 1..=num_envs x \
                 rollout_steps ({steps})",
                self.minibatches
            ),
        );
        self.loss_problems(check);
    }

    /// The checks of A2C's and PPO's loss, and of the settings of REINFORCE they refuse.
    fn loss_problems(&self, check: &mut impl FnMut(bool, String)) {
        check(
            self.clip_coef > 0.0 && self.clip_coef.is_finite(),
            format!("clip_coef = {}: must be a positive number", self.clip_coef),
        );
        for (name, value) in [
            ("value_coef", self.value_coef),
            ("entropy_coef", self.entropy_coef),
        ] {
            check(
                value >= 0.0 && value.is_finite(),
                format!("{name} = {value}: must be a number at least 0"),
            );
        }
        check(
            self.target_kl.is_none_or(|kl| kl > 0.0 && kl.is_finite()),
            "target_kl: must be a positive number (leave it out for no early stop)".into(),
        );
        check(
            (1..=MAX_HIDDEN_SIZE).contains(&self.value_hidden_size),
            format!(
                "value_hidden_size = {}: must be within 1..={MAX_HIDDEN_SIZE}",
                self.value_hidden_size
            ),
        );
        if self.algorithm != Algorithm::Reinforce {
            let name = match self.algorithm {
                Algorithm::A2c => "a2c",
                _ => "ppo",
            };
            check(
                self.baseline == Baseline::None,
                format!("baseline with algorithm = {name}: the learned value is its baseline"),
            );
            check(
                !self.restart_return_at_point,
                format!(
                    "restart_return_at_point with algorithm = {name}: its returns come from GAE"
                ),
            );
            check(
                self.trajectories_per_update == 1,
                format!(
                    "trajectories_per_update with algorithm = {name}: it plays num_envs \
                     emulators instead"
                ),
            );
        }
    }
}
