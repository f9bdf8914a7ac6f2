//! The model card of an exported folder, its `README.md`, as the Hugging Face Hub reads it.

use std::path::Path;

use pong_env::{GameRules, Protocol};

use super::{describe, protocol_name, PortableConfig, Provenance};
use crate::config::Network;
use crate::eval::Evaluation;

/// The model card: Hugging Face's YAML front matter (with a `model-index` of the score, as
/// Stable-Baselines3's and CleanRL's cards give it), then what the agent is and how to use it.
pub(super) fn model_card(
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
