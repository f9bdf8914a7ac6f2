//! Agents compared across protocols (`report --protocols v4,v5,v5-noop`): each model's win rate
//! and score under each protocol's rules, over the same games for every model, and in a
//! sweep each agent's mean and interquartile mean across seeds per protocol. Saved as
//! `protocols.json` in the report folder (and in a sweep's `sweep.json`).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use serde::Serialize;

use super::runs::{AgentRun, SweepAgent};
use super::sweep::{across_seeds, across_seeds_cells, AcrossSeeds};
use super::win_rates::{evaluate_saved, score_with_interval, win_rate_with_interval};
use super::ReportOptions;
use crate::eval::{Evaluation, SavedPolicy};
use crate::files::write_atomically;
use pong_env::{Protocol, RulesOverride};

/// The file of the runs' scores per protocol in the report folder.
pub(super) const PROTOCOLS_FILE: &str = "protocols.json";

/// One model's evaluation under one protocol.
#[derive(Serialize)]
pub(super) struct ProtocolScore {
    pub protocol: Protocol,
    #[serde(flatten)]
    pub evaluation: Evaluation,
}

/// One model's evaluations, a protocol each.
#[derive(Serialize)]
pub(super) struct ModelScores {
    /// The run's name (the agent's, or `agent/seed-S` in a sweep).
    pub model: String,
    pub scores: Vec<ProtocolScore>,
}

/// An agent of a sweep under one protocol: its seeds' win rates and scores, across seeds.
#[derive(Serialize)]
pub(super) struct AgentUnderProtocol {
    pub agent: String,
    pub protocol: Protocol,
    pub seeds: usize,
    pub win_rate: AcrossSeeds,
    pub score: AcrossSeeds,
    /// The lowest seed's score: a goal "on every seed" is met when this one meets it.
    pub lowest_score: f64,
}

/// What a sweep's report keeps of the protocols, in `sweep.json`.
#[derive(Serialize)]
pub(super) struct SweepProtocols {
    pub per_seed: Vec<ModelScores>,
    pub across_seeds: Vec<AgentUnderProtocol>,
}

/// The rules of `protocol` in place of a run's own, whole.
fn rules_of(protocol: Protocol) -> RulesOverride {
    let rules = protocol.rules();
    RulesOverride {
        frameskip: Some(rules.frameskip),
        sticky_action_probability: Some(rules.sticky_action_probability),
        noop_max: Some(rules.noop_max),
    }
}

/// `run`'s model evaluated under each protocol asked for (saved beside it, as every other
/// evaluation, and played again only when the model or the options change); `None` when the
/// run has no model (the report says so in its win-rate section).
fn score_model(name: &str, run: &AgentRun, options: &ReportOptions) -> Result<Option<ModelScores>> {
    let Ok(policy) = SavedPolicy::load(&run.dir) else {
        return Ok(None);
    };
    let mut scores = Vec::new();
    for &protocol in &options.protocols {
        let saved = evaluate_saved(name, &run.dir, &policy, &rules_of(protocol), options)?;
        scores.push(ProtocolScore {
            protocol,
            evaluation: saved.evaluation,
        });
    }
    Ok(Some(ModelScores {
        model: name.to_string(),
        scores,
    }))
}

/// What each protocol is, and how its games are played, into `md`.
fn write_intro(md: &mut String, options: &ReportOptions) -> Result<()> {
    // After a table, which ends without a blank line.
    writeln!(md, "\n## Across protocols\n")?;
    writeln!(
        md,
        "Each model over the same {} whole games (seed {}) under each protocol's rules, with \
         actions sampled from the policy: the win rate with its 95% Wilson interval, the \
         score (points for minus points against, from -21 to +21) with its 95% Student-t \
         interval over the games. The protocols:\n",
        options.games, options.seed
    )?;
    for protocol in &options.protocols {
        writeln!(
            md,
            "- `{}`: {}; {}.",
            protocol.short_name(),
            protocol.long_name(),
            protocol.rules().describe()
        )?;
    }
    writeln!(md)?;
    Ok(())
}

/// The header of a table with a win-rate and a score column per protocol, after `first`.
fn write_table_header(md: &mut String, first: &str, protocols: &[Protocol]) -> Result<()> {
    let mut header = format!("| {first} |");
    for p in protocols {
        let p = p.short_name();
        write!(header, " {p}: win rate (95% CI) | {p}: score (95% CI) |")?;
    }
    writeln!(md, "{header}")?;
    writeln!(md, "|---|{}", "---|---|".repeat(protocols.len()))?;
    Ok(())
}

/// A model's row of that table.
fn write_model_row(md: &mut String, model: &ModelScores) -> Result<()> {
    let mut row = format!("| {} |", model.model);
    for s in &model.scores {
        write!(
            row,
            " {} | {} |",
            win_rate_with_interval(&s.evaluation),
            score_with_interval(&s.evaluation)
        )?;
    }
    writeln!(md, "{row}")?;
    Ok(())
}

/// The table of every run's model under every protocol into `md`, saved as `protocols.json`
/// in `out`. Nothing when no protocol is asked for.
pub(super) fn write_runs(
    md: &mut String,
    runs: &[&AgentRun],
    out: &Path,
    options: &ReportOptions,
) -> Result<()> {
    if options.protocols.is_empty() {
        return Ok(());
    }
    write_intro(md, options)?;
    let mut models = Vec::new();
    for run in runs {
        if let Some(scores) = score_model(&run.name, run, options)? {
            models.push(scores);
        }
    }
    write_table_header(md, "agent", &options.protocols)?;
    for model in &models {
        write_model_row(md, model)?;
    }
    writeln!(md)?;
    let path = out.join(PROTOCOLS_FILE);
    write_atomically(&path, serde_json::to_string_pretty(&models)?.as_bytes())
}

/// The sweep's agents under every protocol: per seed, and across seeds (mean and IQM with
/// their bootstrap intervals, the lowest seed's score), into `md`; for `sweep.json`. `None`
/// when no protocol is asked for.
pub(super) fn write_sweep(
    md: &mut String,
    agents: &[SweepAgent],
    options: &ReportOptions,
) -> Result<Option<SweepProtocols>> {
    if options.protocols.is_empty() {
        return Ok(None);
    }
    write_intro(md, options)?;
    let mut per_seed = Vec::new();
    let mut across = Vec::new();
    for agent in agents {
        let mut models = Vec::new();
        for (seed, run) in &agent.seeds {
            let name = format!("{}/seed-{seed}", agent.name);
            models.extend(score_model(&name, run, options)?);
        }
        if models.is_empty() {
            continue;
        }
        for (i, &protocol) in options.protocols.iter().enumerate() {
            let of = |f: fn(&Evaluation) -> f64| -> Vec<f64> {
                models.iter().map(|m| f(&m.scores[i].evaluation)).collect()
            };
            let scores = of(|e| e.mean_score);
            across.push(AgentUnderProtocol {
                agent: agent.name.clone(),
                protocol,
                seeds: models.len(),
                win_rate: across_seeds(&of(|e| e.win_rate)),
                lowest_score: scores.iter().copied().fold(f64::INFINITY, f64::min),
                score: across_seeds(&scores),
            });
        }
        per_seed.extend(models);
    }
    writeln!(md, "| agent | protocol | seeds | win rate: mean (95% CI) | IQM (95% CI) | score: mean (95% CI) | IQM (95% CI) | lowest seed's score |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|")?;
    for a in &across {
        writeln!(
            md,
            "| {} | {} | {} | {} | {:+.2} |",
            a.agent,
            a.protocol.short_name(),
            a.seeds,
            across_seeds_cells(&a.win_rate, &a.score),
            a.lowest_score
        )?;
    }
    writeln!(md, "\nPer seed:\n")?;
    write_table_header(md, "model", &options.protocols)?;
    for model in &per_seed {
        write_model_row(md, model)?;
    }
    writeln!(md)?;
    Ok(Some(SweepProtocols {
        per_seed,
        across_seeds: across,
    }))
}
