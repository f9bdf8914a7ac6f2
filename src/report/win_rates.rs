//! The win rates and scores: each run's model evaluated over whole games (saved beside the run
//! as `eval.json`, or `eval-frameskip-F-sticky-P[-noop-N].json` under rules other than its own, and
//! evaluated again only when the model's bytes or the options change), and the
//! table of win rate, mean score, training time, episodes and frames beside the paper's agents.

use std::fmt::Write as _;
use std::path::Path;

use crate::eval::SavedPolicy;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::markdown::hours;
use super::runs::AgentRun;
use super::ReportOptions;
use crate::eval::{evaluate, rules_of_model, Evaluation};
use crate::files::write_atomically;
use crate::play::ActionChoice;
use crate::run_dir::MODEL_STEM;
use pong_env::{GameRules, RulesOverride};

/// The file beside a run that holds its saved evaluation under its own rules.
const EVAL_FILE: &str = "eval.json";

/// The file beside a run (trained under `own` rules) that holds its evaluation under `rules`:
/// `eval.json` under its own, else one named by the rules, so that evaluations under other
/// rules are kept beside it and not made again.
fn eval_file(own: GameRules, rules: GameRules) -> String {
    if rules == own {
        return EVAL_FILE.to_string();
    }
    format!("eval-{}.json", rules.file_part())
}

/// The paper's agents table: (agent, train time, win rate, emulator frames).
const PAPER_AGENTS: [(&str, &str, &str, u64); 4] = [
    ("agent1", "12 h 29 min", "~28%", 79_861_221),
    ("agent2", "38 h", "~95%", 335_928_545),
    ("agent3", "35 h", "~95%", 367_556_707),
    ("agent4", "109 h", "~62%", 506_007_959),
];

/// The paper's win rate of the agent called `agent`, if the paper has one of that name.
pub(super) fn paper_win_rate(agent: &str) -> Option<&'static str> {
    PAPER_AGENTS
        .iter()
        .find(|(a, ..)| *a == agent)
        .map(|(_, _, w, _)| *w)
}

/// The evaluation saved beside a run, if it is of the run's current model: what `eval --json`
/// prints, with what it was made of. A file lacking a field (written before the mean score
/// was recorded, or keyed on the model's modification time as before) is not read, and the
/// model is evaluated again; one lacking only the point streaks, which the report does not
/// show, is read with them at zero.
#[derive(Serialize, Deserialize)]
pub(super) struct SavedEvaluation {
    /// [`model_digest`] of the model evaluated.
    pub model_sha256: String,
    pub seed: u64,
    #[serde(flatten)]
    pub evaluation: Evaluation,
}

/// The SHA-256 of the model file in `dir` (a run's `model.mpk`, else an exported folder's
/// `model.safetensors`), in hex: what a saved evaluation is of. Its bytes, not its
/// modification time, so that a copied or freshly cloned run keeps its evaluation, and a
/// model written again with other weights does not.
pub fn model_digest(dir: &Path) -> Result<String> {
    use sha2::{Digest, Sha256};
    // The file `SavedPolicy::load` reads for `dir`.
    let path = crate::export::portable_files(dir, None).map_or_else(
        || dir.join(format!("{MODEL_STEM}.mpk")),
        |(weights, _)| weights,
    );
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    Ok(format!("{:x}", Sha256::digest(bytes)))
}

/// The win rate of `run`'s model `policy`: the saved one if it is of this model and these
/// options (and `fresh_eval` is not asked for), else a new evaluation, which is saved.
pub(super) fn win_rate(
    run: &AgentRun,
    policy: &SavedPolicy,
    options: &ReportOptions,
) -> Result<SavedEvaluation> {
    evaluate_saved(&run.name, &run.dir, policy, &options.rules, options)
}

/// The evaluation of the model `policy` in `dir` (a run or a snapshot of one, called `name`)
/// under its own rules with `asked` in place: the one saved in `dir` if it is of this model
/// and these options, else a new one, saved.
pub(super) fn evaluate_saved(
    name: &str,
    dir: &Path,
    policy: &SavedPolicy,
    asked: &RulesOverride,
    options: &ReportOptions,
) -> Result<SavedEvaluation> {
    let own = rules_of_model(dir)?.map_or_else(GameRules::default, |(r, _)| r);
    let rules = asked.apply(own);
    let path = dir.join(eval_file(own, rules));
    let digest = model_digest(dir)?;
    if !options.fresh_eval {
        if let Some(saved) = std::fs::read_to_string(&path)
            .ok()
            .and_then(|s| serde_json::from_str::<SavedEvaluation>(&s).ok())
        {
            if saved.model_sha256 == digest
                && saved.evaluation.rules == rules
                && saved.evaluation.games == options.games
                && saved.seed == options.seed
            {
                return Ok(saved);
            }
        }
    }
    eprintln!(
        "report: evaluating {name} over {} games under {}",
        options.games,
        rules.describe()
    );
    let evaluation = evaluate(
        policy,
        rules,
        options.games,
        options.seed,
        ActionChoice::Sample,
        options.threads,
    )?;
    let saved = SavedEvaluation {
        model_sha256: digest,
        seed: options.seed,
        evaluation,
    };
    write_atomically(&path, serde_json::to_string_pretty(&saved)?.as_bytes())?;
    Ok(saved)
}

/// The table of each evaluated run's win rate, mean score, training time, episodes and
/// frames, beside the paper's agent of the same name.
pub(super) fn write_win_rate_table(
    md: &mut String,
    rows: &[(&AgentRun, SavedEvaluation)],
) -> Result<()> {
    writeln!(md, "## Win rate, score, training time, episodes, frames\n")?;
    writeln!(
        md,
        "Win rate over whole games with actions sampled from the policy, as the paper evaluated, \
         with its 95% Wilson interval; the score is the mean over the games of points for minus \
         points against (from -21 to +21, as Pong is reported in the field), with its 95% \
         Student-t interval.\n"
    )?;
    writeln!(md, "| agent | games | win rate (95% CI) | score (95% CI) | points for / against | training time | episodes | emulator frames | paper: time | win rate | frames |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|")?;
    for (run, saved) in rows {
        let e = &saved.evaluation;
        // A model without training logs (imported, exported) has no training to show.
        let (time, episodes, frames) = match run.metrics.last() {
            Some(last) => (
                hours(last.wall_clock_s),
                last.episode.to_string(),
                last.total_frames.to_string(),
            ),
            None => ("-".into(), "-".into(), "-".into()),
        };
        let paper = PAPER_AGENTS
            .iter()
            .find(|(a, ..)| *a == run.name)
            .map_or("| - | - | -".to_string(), |(_, t, w, f)| {
                format!("| {t} | {w} | {f}")
            });
        writeln!(
            md,
            "| {} | {} | {} | {} | {:.2} / {:.2} | {} | {} | {} {paper} |",
            run.name,
            e.games,
            win_rate_with_interval(e),
            score_with_interval(e),
            e.mean_points_for,
            e.mean_points_against,
            time,
            episodes,
            frames,
        )?;
    }
    Ok(())
}

/// The win rate and its interval in percent, such as `52.0% (40.0-64.0%)`.
pub(super) fn win_rate_with_interval(e: &Evaluation) -> String {
    format!(
        "{:.1}% ({:.1}-{:.1}%)",
        100.0 * e.win_rate,
        100.0 * e.win_rate_low,
        100.0 * e.win_rate_high
    )
}

/// The mean score and its interval, such as `+6.20 (+4.90 to +7.50)`.
pub(super) fn score_with_interval(e: &Evaluation) -> String {
    format!(
        "{:+.2} ({:+.2} to {:+.2})",
        e.mean_score, e.mean_score_low, e.mean_score_high
    )
}
