//! The rules of the game beside the policy's choices: how many frames a step takes, how often
//! the emulator keeps the previous action, how a game starts. Training, evaluation, recording
//! and reports all play under one [`GameRules`], checked here once; [`RulesOverride`] is the
//! same rules asked for in place of a run's own (the flags `--frameskip`,
//! `--sticky-action-probability`, `--noop-max`). A new rule is a field of both, its check and
//! its words below.
//!
//! The action set is not among them: it is the policy's (its number of outputs), so a policy
//! is always played with the actions it was trained on.

use serde::{Deserialize, Serialize};

/// The most emulator frames a step may take (ALE's Pong-v5 takes 4).
pub const MAX_FRAMESKIP: u32 = 64;

/// The most no-op frames an episode may start with: the field's 30, long before the first
/// serve can be scored, so that no point passes unseen before the episode begins.
pub const MAX_NOOP: u32 = 30;

/// How the emulator plays besides the policy; the defaults are `ALE/Pong-v5`'s, the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GameRules {
    /// Emulator frames per step; the step's reward is the sum of theirs.
    pub frameskip: u32,
    /// Probability that the emulator repeats the previous frame's action, decided every frame.
    pub sticky_action_probability: f32,
    /// No-op starts: each episode begins after 1 to `noop_max` NOOP frames, their number drawn
    /// from the episode's generator, as the field's `NoopResetEnv` starts Atari games (30);
    /// 0, as Pong-v5, starts every game on the same frame. Files saved before it was recorded
    /// were of none.
    #[serde(default)]
    pub noop_max: u32,
}

impl Default for GameRules {
    fn default() -> Self {
        Self {
            frameskip: 4,
            sticky_action_probability: 0.25,
            noop_max: 0,
        }
    }
}

/// A rule outside the values it may take.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{rule} = {value}: must be {requirement}")]
pub struct RuleProblem {
    /// The rule's name, as a config file spells it (a flag is `--` and the name in kebab case).
    pub rule: &'static str,
    /// The value given.
    pub value: String,
    /// What the value must be.
    pub requirement: String,
}

impl RuleProblem {
    /// The problem in terms of the command-line flag that gave the value.
    pub fn as_flag(&self) -> String {
        format!(
            "--{} {}: must be {}",
            self.rule.replace('_', "-"),
            self.value,
            self.requirement
        )
    }
}

impl GameRules {
    /// Every rule outside the values it may take (none: the rules can be played).
    pub fn problems(&self) -> Vec<RuleProblem> {
        let mut problems = Vec::new();
        let mut check = |ok: bool, rule, value: String, requirement: String| {
            if !ok {
                problems.push(RuleProblem {
                    rule,
                    value,
                    requirement,
                });
            }
        };
        check(
            (1..=MAX_FRAMESKIP).contains(&self.frameskip),
            "frameskip",
            self.frameskip.to_string(),
            format!("within 1..={MAX_FRAMESKIP}"),
        );
        check(
            (0.0..=1.0).contains(&self.sticky_action_probability),
            "sticky_action_probability",
            self.sticky_action_probability.to_string(),
            "within [0, 1]".into(),
        );
        check(
            self.noop_max <= MAX_NOOP,
            "noop_max",
            self.noop_max.to_string(),
            format!("at most {MAX_NOOP}"),
        );
        problems
    }

    /// The rules in words: `frameskip 4, sticky actions 0.25, no-op starts up to 0`.
    pub fn describe(&self) -> String {
        format!(
            "frameskip {}, sticky actions {}, no-op starts up to {}",
            self.frameskip, self.sticky_action_probability, self.noop_max
        )
    }

    /// The rules as a file-name part, `frameskip-4-sticky-0.25`, with `-noop-N` where games
    /// start after no-ops (names of files saved before that rule was recorded stay valid).
    pub fn file_part(&self) -> String {
        let noops = match self.noop_max {
            0 => String::new(),
            n => format!("-noop-{n}"),
        };
        format!(
            "frameskip-{}-sticky-{}{noops}",
            self.frameskip, self.sticky_action_probability
        )
    }
}

/// The rule sets the field scores Pong under, by the names agents are compared by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Protocol {
    /// `PongNoFrameskip-v4` as CleanRL and RL Zoo wrap it: frameskip 4, no sticky actions,
    /// 1-30 no-op frames at each start.
    V4,
    /// `ALE/Pong-v5`, the paper's (Machado et al. 2018): frameskip 4, sticky actions 0.25,
    /// every game from the same frame.
    V5,
    /// `ALE/Pong-v5` with 1-30 no-op frames at each start.
    V5Noop,
}

impl Protocol {
    pub const ALL: [Protocol; 3] = [Protocol::V4, Protocol::V5, Protocol::V5Noop];

    pub fn rules(self) -> GameRules {
        let (sticky_action_probability, noop_max) = match self {
            Protocol::V4 => (0.0, 30),
            Protocol::V5 => (0.25, 0),
            Protocol::V5Noop => (0.25, 30),
        };
        GameRules {
            frameskip: 4,
            sticky_action_probability,
            noop_max,
        }
    }

    /// Its short name, as `--protocols` takes it: `v4`, `v5`, `v5-noop`.
    pub fn short_name(self) -> &'static str {
        match self {
            Protocol::V4 => "v4",
            Protocol::V5 => "v5",
            Protocol::V5Noop => "v5-noop",
        }
    }

    /// Its name in the field's terms.
    pub fn long_name(self) -> &'static str {
        match self {
            Protocol::V4 => "PongNoFrameskip-v4 (no sticky actions, 1-30 no-op starts)",
            Protocol::V5 => "ALE/Pong-v5 (sticky actions 0.25)",
            Protocol::V5Noop => "ALE/Pong-v5 with 1-30 no-op starts",
        }
    }

    /// The protocol these rules are, if any.
    pub fn of(rules: &GameRules) -> Option<Protocol> {
        Protocol::ALL.into_iter().find(|p| p.rules() == *rules)
    }
}

/// Rules asked for in place of a run's own: each `None` keeps the run's. The field reports
/// Pong under rules of its own (CleanRL's and RL Zoo's `PongNoFrameskip-v4`: no sticky
/// actions, up to 30 no-op frames at each start), so an agent is often scored under both.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct RulesOverride {
    /// Emulator frames per step [default: the run's, from its config.json, else 4].
    #[cfg_attr(feature = "clap", arg(long, value_name = "N"))]
    pub frameskip: Option<u32>,
    /// Probability that the emulator repeats the previous action on a frame [default: the
    /// run's, else 0.25].
    #[cfg_attr(feature = "clap", arg(long, value_name = "P"))]
    pub sticky_action_probability: Option<f32>,
    /// Each game begins after 1 to N NOOP frames (the field's no-op starts: 30) [default: the
    /// run's, else 0].
    #[cfg_attr(feature = "clap", arg(long, value_name = "N"))]
    pub noop_max: Option<u32>,
}

impl RulesOverride {
    /// The values asked for that no game can be played with.
    pub fn problems(&self) -> Vec<RuleProblem> {
        // The defaults are valid, so every problem is of a value asked for.
        self.apply(GameRules::default()).problems()
    }

    /// Whether nothing is asked for: every run keeps its own rules.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }

    /// `rules` with what is asked for in place.
    pub fn apply(&self, rules: GameRules) -> GameRules {
        GameRules {
            frameskip: self.frameskip.unwrap_or(rules.frameskip),
            sticky_action_probability: self
                .sticky_action_probability
                .unwrap_or(rules.sticky_action_probability),
            noop_max: self.noop_max.unwrap_or(rules.noop_max),
        }
    }

    /// What is asked for, as a file-name suffix such as `-sticky-0` (empty when nothing is).
    pub fn suffix(&self) -> String {
        self.parts(|name, value| format!("-{name}-{value}"))
            .concat()
    }

    /// What is asked for, in words, such as `sticky actions 0`.
    pub fn describe(&self) -> String {
        self.parts(|name, value| match name {
            "sticky" => format!("sticky actions {value}"),
            "noop" => format!("up to {value} no-op frames at each start"),
            _ => format!("{name} {value}"),
        })
        .join(", ")
    }

    /// Each rule asked for, by its short name (`frameskip`, `sticky`, `noop`) and value.
    fn parts(&self, part: impl Fn(&str, String) -> String) -> Vec<String> {
        [
            self.frameskip.map(|f| ("frameskip", f.to_string())),
            self.sticky_action_probability
                .map(|p| ("sticky", p.to_string())),
            self.noop_max.map(|n| ("noop", n.to_string())),
        ]
        .into_iter()
        .flatten()
        .map(|(name, value)| part(name, value))
        .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pong_v5s_rules_are_valid_and_each_bad_rule_is_named() {
        assert!(GameRules::default().problems().is_empty());
        let bad = GameRules {
            frameskip: 0,
            sticky_action_probability: 1.5,
            noop_max: MAX_NOOP + 1,
        };
        let named: Vec<_> = bad.problems().iter().map(|p| p.to_string()).collect();
        assert_eq!(
            named,
            [
                "frameskip = 0: must be within 1..=64",
                "sticky_action_probability = 1.5: must be within [0, 1]",
                "noop_max = 31: must be at most 30",
            ]
        );
    }

    #[test]
    fn an_override_names_the_flag_and_changes_only_what_it_asks_for() {
        let asked = RulesOverride {
            sticky_action_probability: Some(0.0),
            noop_max: Some(30),
            ..RulesOverride::default()
        };
        assert!(asked.problems().is_empty());
        assert_eq!(
            asked.apply(GameRules::default()),
            GameRules {
                frameskip: 4,
                sticky_action_probability: 0.0,
                noop_max: 30
            }
        );
        assert_eq!(asked.suffix(), "-sticky-0-noop-30");
        assert_eq!(
            asked.describe(),
            "sticky actions 0, up to 30 no-op frames at each start"
        );
        let bad = RulesOverride {
            frameskip: Some(65),
            ..RulesOverride::default()
        };
        assert_eq!(
            bad.problems()[0].as_flag(),
            "--frameskip 65: must be within 1..=64"
        );
        assert!(RulesOverride::default().is_empty());
        assert_eq!(RulesOverride::default().suffix(), "");
    }

    #[test]
    fn file_parts_keep_the_names_of_files_saved_before_no_op_starts() {
        assert_eq!(GameRules::default().file_part(), "frameskip-4-sticky-0.25");
        let noops = GameRules {
            noop_max: 30,
            ..GameRules::default()
        };
        assert_eq!(noops.file_part(), "frameskip-4-sticky-0.25-noop-30");
    }
}
