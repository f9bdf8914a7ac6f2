//! The report of a sweep (`DIR/<agent>/seed-<S>/`, each an ordinary run): Table I per seed and
//! pooled over the seeds, the learning curves across seeds with bootstrap bands, and each
//! agent's final win rate and score per seed and across seeds (mean, interquartile mean and
//! their percentile bootstrap intervals, as rliable makes them), also saved as `sweep.json`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::Serialize;

use super::conclusions::{self, Conclusions};
use super::episode_wins::{self, EpisodeWins};
use super::markdown::{self, hours};
use super::protocols::{self, SweepProtocols};
use super::runs::{AgentRun, SweepAgent};
use super::seeds::{
    bootstrap_interval, iqm, mean, resample_indices, Interval, BOOTSTRAP_SEED, RESAMPLES,
};
use super::statistics::{
    against_paper, metric_values, paper_columns, paper_values, summarize, Summary, METRICS,
};
use super::win_rates::{
    paper_win_rate, score_with_interval, win_rate, win_rate_with_interval, SavedEvaluation,
};
use super::{milestones, sweep_curves, weights, ReportOptions};
use crate::eval::SavedPolicy;
use crate::files::write_atomically;
use crate::run_dir::RunDir;

/// The file of the across-seed numbers in the report folder.
pub(super) const SWEEP_FILE: &str = "sweep.json";

/// How the across-seed statistics are made, as the report and `sweep.json` state it.
fn method() -> String {
    format!(
        "Across seeds: the mean; the interquartile mean (IQM) as scipy's trim_mean(x, 0.25) \
         that rliable uses: the seeds' values sorted, floor(n / 4) of them dropped from each \
         end (none with fewer than 4 seeds, where the IQM is the mean), the mean of the rest; \
         95% intervals by the percentile bootstrap: {RESAMPLES} resamples of the seeds with \
         replacement (ChaCha8 seeded with {BOOTSTRAP_SEED}, so the report is the same each \
         time), the statistic of each, and the 2.5% and 97.5% quantiles of those \
         (interpolated linearly between order statistics, as numpy's default). With one seed \
         an interval is that seed's value."
    )
}

/// A statistic across seeds: the mean and the IQM with their 95% bootstrap intervals.
#[derive(Debug, Serialize)]
pub(super) struct AcrossSeeds {
    pub mean: f64,
    pub mean_ci: Interval,
    pub iqm: f64,
    pub iqm_ci: Interval,
}

/// The mean, the IQM and their intervals of the seeds' `values`.
pub(super) fn across_seeds(values: &[f64]) -> AcrossSeeds {
    let resamples = resample_indices(values.len(), RESAMPLES, BOOTSTRAP_SEED);
    AcrossSeeds {
        mean: mean(values),
        mean_ci: bootstrap_interval(values, mean, &resamples),
        iqm: iqm(values),
        iqm_ci: bootstrap_interval(values, iqm, &resamples),
    }
}

/// One seed's final evaluation.
#[derive(Serialize)]
pub(super) struct SeedResult {
    pub seed: u64,
    pub games: u64,
    pub win_rate: f64,
    /// Mean points for minus points against over the games.
    pub score: f64,
    /// The score's 95% Student-t interval over the games.
    pub score_low: f64,
    pub score_high: f64,
}

/// An agent's final evaluations, per seed and across them.
#[derive(Serialize)]
pub(super) struct AgentResult {
    pub agent: String,
    pub seeds: Vec<SeedResult>,
    pub win_rate: AcrossSeeds,
    pub score: AcrossSeeds,
}

#[derive(Serialize)]
struct SweepResult {
    method: String,
    resamples: usize,
    bootstrap_seed: u64,
    agents: Vec<AgentResult>,
    /// The share of training episodes won, per seed and across seeds, by window.
    training_episode_wins: Vec<AgentEpisodeWins>,
    /// Each seed's model under each protocol of `--protocols`, and across seeds.
    #[serde(skip_serializing_if = "Option::is_none")]
    protocols: Option<SweepProtocols>,
    /// The paper's conclusions that the sweep's agents allow checking.
    #[serde(skip_serializing_if = "Option::is_none")]
    paper_conclusions: Option<Conclusions>,
}

/// An agent's training-episode win rates: each seed's, and across seeds by window.
#[derive(Serialize)]
struct AgentEpisodeWins {
    agent: String,
    seeds: Vec<(u64, Vec<EpisodeWins>)>,
    /// Per window (as [`episode_wins::WINDOWS`]), the seeds' win rates across seeds.
    across_seeds: Vec<(&'static str, AcrossSeeds)>,
}

/// Writes the report of the sweep in `root` into `out`.
pub(super) fn write_sweep_report(
    root: &Path,
    agents: &[SweepAgent],
    left_out: &[PathBuf],
    out: &Path,
    options: &ReportOptions,
) -> Result<()> {
    let mut md = String::new();
    markdown::write_header(&mut md, root, &options.rules)?;
    write_intro(&mut md, agents, left_out)?;
    write_table_i(&mut md, agents, out)?;
    sweep_curves::write_curves(&mut md, agents, out)?;
    write_weights(&mut md, agents, out)?;
    let results = write_win_rates(&mut md, agents, options)?;
    let training_episode_wins = write_episode_wins(&mut md, agents)?;
    let paper_conclusions = conclusions::write_conclusions(&mut md, agents, &results)?;
    let protocols = protocols::write_sweep(&mut md, agents, options)?;
    let sweep = SweepResult {
        protocols,
        method: method(),
        resamples: RESAMPLES,
        bootstrap_seed: BOOTSTRAP_SEED,
        agents: results,
        training_episode_wins,
        paper_conclusions,
    };
    let path = out.join(SWEEP_FILE);
    write_atomically(&path, serde_json::to_string_pretty(&sweep)?.as_bytes())?;
    milestones::write_milestones(&mut md, &milestones::sweep_runs(agents), out, options)?;
    markdown::save(&md, out)
}

/// What the sweep holds, and what a sweep's report leaves to the reports of its runs.
fn write_intro(md: &mut String, agents: &[SweepAgent], left_out: &[PathBuf]) -> Result<()> {
    writeln!(md, "## Sweep\n")?;
    writeln!(
        md,
        "{} {}, each trained from several seeds (`<agent>/seed-<S>/`):\n",
        agents.len(),
        if agents.len() == 1 { "agent" } else { "agents" }
    )?;
    for agent in agents {
        let seeds: Vec<String> = agent.seeds.iter().map(|(s, _)| s.to_string()).collect();
        writeln!(md, "- {}: seeds {}", agent.name, seeds.join(", "))?;
    }
    writeln!(md)?;
    for dir in left_out {
        writeln!(
            md,
            "Left out: {} (no complete episode yet).\n",
            dir.display()
        )?;
    }
    // A run is finished only once it wrote so, last of all its files.
    for agent in agents {
        for (seed, run) in &agent.seeds {
            if RunDir::new(&run.dir).finished().is_none() {
                writeln!(
                    md,
                    "Not finished: {}/seed-{seed}, at episode {}; its figures are of the run so \
                     far.\n",
                    agent.name,
                    run.metrics.len()
                )?;
            }
        }
    }
    Ok(())
}

/// Figure 3 for every seed of every agent: its final model's first-layer weights.
fn write_weights(md: &mut String, agents: &[SweepAgent], out: &Path) -> Result<()> {
    weights::write_intro(md)?;
    for (_, run) in agents.iter().flat_map(|a| &a.seeds) {
        match SavedPolicy::load(&run.dir) {
            Ok(policy) => weights::write_policy_weights(md, run, &policy, out)?,
            Err(e) => writeln!(md, "{}: no model to draw ({e}).\n", run.name)?,
        }
    }
    Ok(())
}

/// One row of Table I: `agent`, which seeds (`which`), `metric`, its summary and the paper's.
fn write_table_i_row(
    md: &mut String,
    agent: &str,
    which: &str,
    metric: &str,
    s: &Summary,
) -> Result<()> {
    writeln!(
        md,
        "| {agent} | {which} | {metric} | {} | {:.2} | {:.2} | {:.2} | {:.2} {} |",
        s.n,
        s.mean,
        s.variance,
        s.std,
        s.sem,
        paper_columns(agent, metric)
    )?;
    Ok(())
}

/// Table I of every seed and pooled over each agent's seeds (all their episodes), beside the
/// paper's values, into `md` and `table1.json`.
fn write_table_i(md: &mut String, agents: &[SweepAgent], out: &Path) -> Result<()> {
    #[derive(Serialize)]
    struct Row<'a> {
        agent: &'a str,
        /// None: pooled over the seeds.
        seed: Option<u64>,
        metric: &'a str,
        summary: Summary,
    }
    writeln!(md, "## Table I per seed and pooled\n")?;
    writeln!(
        md,
        "Each seed over its episodes, and pooled: over all the agent's seeds' episodes \
         together.\n"
    )?;
    writeln!(md, "| agent | seeds | metric | episodes | mean | variance | std | SEM | paper: mean | variance | std | SEM |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|")?;
    let mut table = Vec::new();
    let mut against = String::new();
    for metric in METRICS {
        for agent in agents {
            let name = agent.name.as_str();
            let mut pooled = Vec::new();
            for (seed, run) in &agent.seeds {
                let values = metric_values(run, metric);
                let summary = summarize(&values);
                write_table_i_row(md, name, &format!("seed-{seed}"), metric, &summary)?;
                table.push(Row {
                    agent: name,
                    seed: Some(*seed),
                    metric,
                    summary,
                });
                pooled.extend(values);
            }
            let summary = summarize(&pooled);
            if let Some(paper) = paper_values(name, metric) {
                let cells: Vec<String> = [summary.mean, summary.variance, summary.std, summary.sem]
                    .iter()
                    .zip(paper)
                    .map(|(ours, paper)| against_paper(*ours, paper))
                    .collect();
                writeln!(against, "| {name} | {metric} | {} |", cells.join(" | "))?;
            }
            let n = agent.seeds.len();
            let which = format!("pooled ({n} seed{})", if n == 1 { "" } else { "s" });
            write_table_i_row(md, name, &which, metric, &summary)?;
            table.push(Row {
                agent: name,
                seed: None,
                metric,
                summary,
            });
        }
    }
    writeln!(md)?;
    write_against_paper(md, &against)?;
    let path = out.join("table1.json");
    write_atomically(&path, serde_json::to_string_pretty(&table)?.as_bytes())
}

/// The paper's agents' pooled Table I `rows`, every cell beside the paper's with the
/// difference in percent.
fn write_against_paper(md: &mut String, rows: &str) -> Result<()> {
    if rows.is_empty() {
        return Ok(());
    }
    writeln!(
        md,
        "Pooled over the seeds, each cell beside the paper's (paper, difference relative to \
         the paper's value: negative is lower):\n"
    )?;
    writeln!(md, "| agent | metric | mean | variance | std | SEM |")?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    md.push_str(rows);
    writeln!(md)?;
    Ok(())
}

/// The final evaluation of each of `agent`'s seeds that has a model (saved as `eval.json`, or
/// played now); a seed without one is noted in `md` and left out.
fn evaluate_seeds<'a>(
    md: &mut String,
    agent: &'a SweepAgent,
    options: &ReportOptions,
) -> Result<Vec<(u64, &'a AgentRun, SavedEvaluation)>> {
    let mut evaluated = Vec::new();
    for (seed, run) in &agent.seeds {
        let policy = match SavedPolicy::load(&run.dir) {
            Ok(p) => p,
            Err(e) => {
                writeln!(md, "{}: no model to evaluate ({e}); left out.\n", run.name)?;
                continue;
            }
        };
        evaluated.push((*seed, run, win_rate(run, &policy, options)?));
    }
    Ok(evaluated)
}

/// The final win rate and score of every seed, and across each agent's seeds, into `md`; for
/// `sweep.json`.
fn write_win_rates(
    md: &mut String,
    agents: &[SweepAgent],
    options: &ReportOptions,
) -> Result<Vec<AgentResult>> {
    writeln!(md, "## Final win rate and score across seeds\n")?;
    writeln!(
        md,
        "Each seed's model over {} whole games with actions sampled from the policy, as the \
         paper evaluated (95% Wilson interval); the score is the mean over the games of points \
         for minus points against (95% Student-t interval over the games). {}\n",
        options.games,
        method()
    )?;
    let mut per_seed = String::new();
    let mut results = Vec::new();
    for agent in agents {
        let evaluated = evaluate_seeds(md, agent, options)?;
        for (seed, run, e) in &evaluated {
            write_seed_row(&mut per_seed, &agent.name, *seed, run, e)?;
        }
        if !evaluated.is_empty() {
            results.push(agent_result(&agent.name, &evaluated));
        }
    }
    writeln!(md, "| agent | seeds | win rate: mean (95% CI) | IQM (95% CI) | score: mean (95% CI) | IQM (95% CI) | paper: win rate |")?;
    writeln!(md, "|---|---|---|---|---|---|---|")?;
    for r in &results {
        let (w, s) = (&r.win_rate, &r.score);
        writeln!(
            md,
            "| {} | {} | {} | {} |",
            r.agent,
            r.seeds.len(),
            across_seeds_cells(w, s),
            paper_win_rate(&r.agent).unwrap_or("-"),
        )?;
    }
    writeln!(md, "\nPer seed:\n")?;
    writeln!(md, "| agent | seed | games | win rate (95% CI) | score (95% CI) | points for / against | training time | episodes | emulator frames |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|")?;
    md.push_str(&per_seed);
    writeln!(md)?;
    Ok(results)
}

/// The share of training episodes won by every seed, and across each agent's seeds (the
/// mean and IQM of the seeds' rates, with their bootstrap intervals), into `md`; for
/// `sweep.json`.
fn write_episode_wins(md: &mut String, agents: &[SweepAgent]) -> Result<Vec<AgentEpisodeWins>> {
    writeln!(
        md,
        "## Win rate in the training episodes, per seed and across seeds
"
    )?;
    writeln!(
        md,
        "{}
",
        episode_wins::EXPLANATION
    )?;
    writeln!(md, "{}\n", method())?;
    let mut all = Vec::new();
    let mut across_md = String::new();
    episode_wins::write_header(md, "agent, seed")?;
    for agent in agents {
        let mut seeds = Vec::new();
        for (seed, run) in &agent.seeds {
            let windows = episode_wins::episode_wins(&run.metrics);
            let name = format!("{}, seed {seed}", agent.name);
            episode_wins::write_row(md, &name, &windows, paper_win_rate(&agent.name))?;
            seeds.push((*seed, windows));
        }
        let across_seeds: Vec<(&'static str, AcrossSeeds)> = episode_wins::WINDOWS
            .iter()
            .enumerate()
            .map(|(i, (window, _))| {
                let rates: Vec<f64> = seeds.iter().map(|(_, w)| w[i].win_rate).collect();
                (*window, across_seeds(&rates))
            })
            .collect();
        let cells: Vec<String> = across_seeds
            .iter()
            .map(|(_, a)| {
                format!(
                    "{} | {}",
                    percent(a.mean, a.mean_ci),
                    percent(a.iqm, a.iqm_ci)
                )
            })
            .collect();
        writeln!(
            across_md,
            "| {} | {} | {} | {} |",
            agent.name,
            seeds.len(),
            cells.join(" | "),
            paper_win_rate(&agent.name).unwrap_or("-")
        )?;
        all.push(AgentEpisodeWins {
            agent: agent.name.clone(),
            seeds,
            across_seeds,
        });
    }
    let windows: Vec<String> = episode_wins::WINDOWS
        .iter()
        .map(|(w, _)| format!("{w}: mean (95% CI) | IQM (95% CI)"))
        .collect();
    writeln!(md, "\nAcross seeds:\n")?;
    writeln!(
        md,
        "| agent | seeds | {} | paper: win rate |",
        windows.join(" | ")
    )?;
    writeln!(
        md,
        "|---|---|{}---|",
        "---|---|".repeat(episode_wins::WINDOWS.len())
    )?;
    md.push_str(&across_md);
    writeln!(md)?;
    Ok(all)
}

/// An agent's seeds' results and the statistics across them.
fn agent_result(agent: &str, evaluated: &[(u64, &AgentRun, SavedEvaluation)]) -> AgentResult {
    let seeds: Vec<SeedResult> = evaluated
        .iter()
        .map(|(seed, _, saved)| SeedResult {
            seed: *seed,
            games: saved.evaluation.games,
            win_rate: saved.evaluation.win_rate,
            score: saved.evaluation.mean_score,
            score_low: saved.evaluation.mean_score_low,
            score_high: saved.evaluation.mean_score_high,
        })
        .collect();
    let win_rates: Vec<f64> = seeds.iter().map(|s| s.win_rate).collect();
    let scores: Vec<f64> = seeds.iter().map(|s| s.score).collect();
    AgentResult {
        agent: agent.to_string(),
        win_rate: across_seeds(&win_rates),
        score: across_seeds(&scores),
        seeds,
    }
}

/// The per-seed table's row of `agent`'s `seed`.
fn write_seed_row(
    md: &mut String,
    agent: &str,
    seed: u64,
    run: &AgentRun,
    saved: &SavedEvaluation,
) -> Result<()> {
    let e = &saved.evaluation;
    let last = run.metrics.last().expect("a run has an episode");
    writeln!(
        md,
        "| {agent} | {seed} | {} | {} | {} | {:.2} / {:.2} | {} | {} | {} |",
        e.games,
        win_rate_with_interval(e),
        score_with_interval(e),
        e.mean_points_for,
        e.mean_points_against,
        hours(last.wall_clock_s),
        last.episode,
        last.total_frames,
    )?;
    Ok(())
}

/// The cells of a win rate and a score across seeds: the mean and the IQM of each, with
/// their intervals.
pub(super) fn across_seeds_cells(win_rate: &AcrossSeeds, score: &AcrossSeeds) -> String {
    let (w, s) = (win_rate, score);
    format!(
        "{} | {} | {} | {}",
        percent(w.mean, w.mean_ci),
        percent(w.iqm, w.iqm_ci),
        points(s.mean, s.mean_ci),
        points(s.iqm, s.iqm_ci)
    )
}

/// A win rate and its interval in percent, such as `52.0% (40.0-64.0%)`.
fn percent(value: f64, ci: Interval) -> String {
    format!(
        "{:.1}% ({:.1}-{:.1}%)",
        100.0 * value,
        100.0 * ci.low,
        100.0 * ci.high
    )
}

/// A score and its interval, such as `-3.50 (-6.00 to -1.00)`.
fn points(value: f64, ci: Interval) -> String {
    format!("{value:+.2} ({:+.2} to {:+.2})", ci.low, ci.high)
}
