//! The paper's conclusions, checked one by one on the agents a sweep's report holds: agent 2
//! beats agent 1; agent 3 reaches agent 2's level sooner; agent 3's loss variance is a small
//! fraction of agent 2's and its total-reward variance smaller. Each is checked only where
//! both of its agents are in the report (a folder of sweeps, such as `results/`, holds all
//! three), and saved in `sweep.json` as `paper_conclusions`.

use std::fmt::Write as _;

use anyhow::Result;
use serde::Serialize;

use super::runs::SweepAgent;
use super::seeds::Interval;
use super::statistics::{metric_values, smooth, summarize};
use super::sweep::AgentResult;

/// Episodes of the trailing mean that smooths the reward, as the paper's curves.
const SMOOTHING: usize = 100;
/// The level agent 3 must reach to have "reached agent 2's level": this fraction of the way
/// from where both agents start to where agent 2 ends.
const LEVEL_FRACTION: f64 = 0.9;
/// "A small fraction": agent 3's loss variance under this share of agent 2's.
const SMALL_FRACTION: f64 = 0.1;
/// The paper's Table I variances of agents 2 and 3: loss, total reward.
const PAPER_AGENT2_VARIANCE: (f64, f64) = (165_097.00, 119.93);
const PAPER_AGENT3_VARIANCE: (f64, f64) = (263.11, 80.65);

/// Every conclusion the report's agents allow, in the paper's order.
#[derive(Debug, Serialize)]
pub(super) struct Conclusions {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub agent2_beats_agent1: Option<Beats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub agent3_sooner: Option<Sooner>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub agent3_lower_variance: Option<LowerVariance>,
}

/// Agent 2 against agent 1 on their final models' score over whole games.
#[derive(Debug, Serialize)]
pub(super) struct Beats {
    pub agent1_score: f64,
    pub agent1_interval: Interval,
    pub agent2_score: f64,
    pub agent2_interval: Interval,
    pub agent1_win_rate: f64,
    pub agent2_win_rate: f64,
    /// What the intervals are: over the games (one seed each) or over the seeds.
    pub intervals_over: &'static str,
    pub holds: bool,
    pub intervals_overlap: bool,
}

/// Where one seed's smoothed reward first reached the level.
#[derive(Debug, Serialize)]
pub(super) struct SeedReach {
    pub seed: u64,
    /// None: not by the run's last episode.
    pub episode: Option<u64>,
    pub total_frames: Option<u64>,
    pub last_episode: u64,
    pub last_total_frames: u64,
}

/// Agent 2's and agent 3's way to the level.
#[derive(Debug, Serialize)]
pub(super) struct Sooner {
    /// The smoothed reward both agents start at (the mean over their seeds at episode 100).
    pub start: f64,
    /// Agent 2's final smoothed reward, the mean over its seeds.
    pub agent2_final: f64,
    pub agent3_final: f64,
    /// The level: start + LEVEL_FRACTION (agent2_final - start).
    pub level: f64,
    pub agent2: Vec<SeedReach>,
    pub agent3: Vec<SeedReach>,
    /// The mean over the seeds of the episodes and frames to the level; a seed that did not
    /// reach it counts with its whole run (so the mean is a lower bound).
    pub agent2_episodes: f64,
    pub agent3_episodes: f64,
    pub agent2_frames: f64,
    pub agent3_frames: f64,
    /// None where agent 2 never rose above its start (no level to reach).
    pub holds: Option<bool>,
}

/// Agent 3's variances against agent 2's, pooled over each agent's seeds' episodes.
#[derive(Debug, Serialize)]
pub(super) struct LowerVariance {
    pub agent2_loss: f64,
    pub agent3_loss: f64,
    /// agent3_loss / agent2_loss, and the paper's.
    pub loss_ratio: f64,
    pub paper_loss_ratio: f64,
    /// The lowest and highest ratio of a seed of agent 3 to a seed of agent 2.
    pub loss_ratio_seeds: Interval,
    pub agent2_reward: f64,
    pub agent3_reward: f64,
    /// 1 - agent3_reward / agent2_reward, and the paper's.
    pub reward_reduction: f64,
    pub paper_reward_reduction: f64,
    /// The lowest and highest ratio agent3 / agent2 of a seed's reward variance to a seed's.
    pub reward_ratio_seeds: Interval,
    pub loss_holds: bool,
    pub reward_holds: bool,
}

/// Checks every conclusion that `agents` (with their final evaluations `results`) allow,
/// into `md`; None where the report holds none of the pairs.
pub(super) fn write_conclusions(
    md: &mut String,
    agents: &[SweepAgent],
    results: &[AgentResult],
) -> Result<Option<Conclusions>> {
    let agent = |name: &str| agents.iter().find(|a| a.name == name);
    let result = |name: &str| results.iter().find(|r| r.agent == name);
    let conclusions = Conclusions {
        agent2_beats_agent1: result("agent1")
            .zip(result("agent2"))
            .map(|(a1, a2)| beats(a1, a2)),
        agent3_sooner: agent("agent2")
            .zip(agent("agent3"))
            .map(|(a2, a3)| sooner(a2, a3)),
        agent3_lower_variance: agent("agent2")
            .zip(agent("agent3"))
            .map(|(a2, a3)| lower_variance(a2, a3)),
    };
    if conclusions.agent2_beats_agent1.is_none() && conclusions.agent3_sooner.is_none() {
        return Ok(None);
    }
    writeln!(md, "## The paper's conclusions, checked\n")?;
    if let Some(b) = &conclusions.agent2_beats_agent1 {
        write_beats(md, b)?;
    }
    if let Some(s) = &conclusions.agent3_sooner {
        write_sooner(md, s)?;
    }
    if let Some(v) = &conclusions.agent3_lower_variance {
        write_lower_variance(md, v)?;
    }
    Ok(Some(conclusions))
}

fn beats(agent1: &AgentResult, agent2: &AgentResult) -> Beats {
    // With one seed each the seeds' interval is a point: the games' interval says more.
    let one_seed = agent1.seeds.len() == 1 && agent2.seeds.len() == 1;
    let interval = |r: &AgentResult| {
        if one_seed {
            Interval {
                low: r.seeds[0].score_low,
                high: r.seeds[0].score_high,
            }
        } else {
            r.score.mean_ci
        }
    };
    let (i1, i2) = (interval(agent1), interval(agent2));
    Beats {
        agent1_score: agent1.score.mean,
        agent1_interval: i1,
        agent2_score: agent2.score.mean,
        agent2_interval: i2,
        agent1_win_rate: agent1.win_rate.mean,
        agent2_win_rate: agent2.win_rate.mean,
        intervals_over: if one_seed { "games" } else { "seeds" },
        holds: agent2.score.mean > agent1.score.mean,
        intervals_overlap: i1.high >= i2.low && i2.high >= i1.low,
    }
}

fn write_beats(md: &mut String, b: &Beats) -> Result<()> {
    let verdict = match (b.holds, b.intervals_overlap) {
        (true, false) => "**Holds**",
        (true, true) => "**Holds, but within the spread**: the 95% intervals overlap",
        (false, _) => "**Does not hold**",
    };
    let over = if b.intervals_over == "games" {
        "95% interval over its games"
    } else {
        "95% bootstrap interval over the seeds"
    };
    writeln!(
        md,
        "1. *Agent 2 beats agent 1* (the paper: 95% of games won against 28%). {verdict}. \
         Final models over whole games (mean over the seeds, {over}): agent 2 scores \
         {:+.2} ({:+.2} to {:+.2}) and wins {:.1}%, agent 1 {:+.2} ({:+.2} to {:+.2}) and \
         {:.1}%.\n",
        b.agent2_score,
        b.agent2_interval.low,
        b.agent2_interval.high,
        100.0 * b.agent2_win_rate,
        b.agent1_score,
        b.agent1_interval.low,
        b.agent1_interval.high,
        100.0 * b.agent1_win_rate,
    )?;
    Ok(())
}

/// Each seed's smoothed total reward per episode.
fn smoothed(agent: &SweepAgent) -> Vec<(u64, &super::runs::AgentRun, Vec<f64>)> {
    agent
        .seeds
        .iter()
        .map(|(seed, run)| {
            (
                *seed,
                run,
                smooth(&metric_values(run, "total reward"), SMOOTHING),
            )
        })
        .collect()
}

fn sooner(agent2: &SweepAgent, agent3: &SweepAgent) -> Sooner {
    let (curves2, curves3) = (smoothed(agent2), smoothed(agent3));
    let at_window = |c: &Vec<f64>| c[c.len().min(SMOOTHING) - 1];
    let starts: Vec<f64> = curves2
        .iter()
        .chain(&curves3)
        .map(|(_, _, c)| at_window(c))
        .collect();
    let start = starts.iter().sum::<f64>() / starts.len() as f64;
    let final_of = |curves: &[(u64, &super::runs::AgentRun, Vec<f64>)]| {
        curves.iter().map(|(_, _, c)| c[c.len() - 1]).sum::<f64>() / curves.len() as f64
    };
    let (agent2_final, agent3_final) = (final_of(&curves2), final_of(&curves3));
    let level = start + LEVEL_FRACTION * (agent2_final - start);
    let reaches = |curves: &[(u64, &super::runs::AgentRun, Vec<f64>)]| -> Vec<SeedReach> {
        curves
            .iter()
            .map(|(seed, run, c)| {
                // From the first full window on: the first episodes' means are of a few games.
                let first = (SMOOTHING - 1..c.len()).find(|&i| c[i] >= level);
                let last = run.metrics.last().expect("a run has an episode");
                SeedReach {
                    seed: *seed,
                    episode: first.map(|i| run.metrics[i].episode),
                    total_frames: first.map(|i| run.metrics[i].total_frames),
                    last_episode: last.episode,
                    last_total_frames: last.total_frames,
                }
            })
            .collect()
    };
    let (reach2, reach3) = (reaches(&curves2), reaches(&curves3));
    let mean_of = |r: &[SeedReach], f: fn(&SeedReach) -> u64| {
        r.iter().map(|s| f(s) as f64).sum::<f64>() / r.len() as f64
    };
    let episodes = |s: &SeedReach| s.episode.unwrap_or(s.last_episode);
    let frames = |s: &SeedReach| s.total_frames.unwrap_or(s.last_total_frames);
    let (agent2_episodes, agent3_episodes) =
        (mean_of(&reach2, episodes), mean_of(&reach3, episodes));
    let all_reached = reach3.iter().all(|s| s.episode.is_some());
    Sooner {
        start,
        agent2_final,
        agent3_final,
        level,
        agent2_episodes,
        agent3_episodes,
        agent2_frames: mean_of(&reach2, frames),
        agent3_frames: mean_of(&reach3, frames),
        holds: (agent2_final > start).then_some(all_reached && agent3_episodes < agent2_episodes),
        agent2: reach2,
        agent3: reach3,
    }
}

fn write_sooner(md: &mut String, s: &Sooner) -> Result<()> {
    let verdict = match s.holds {
        Some(true) => "**Holds**",
        Some(false) => "**Does not hold**",
        None => "**Cannot be checked**: agent 2's smoothed reward ends no higher than it starts",
    };
    writeln!(
        md,
        "2. *Agent 3 reaches agent 2's level sooner.* {verdict}. The level: the reward smoothed \
         over {SMOOTHING} episodes {:.0}% of the way from where both agents start ({:+.2}, \
         the mean over their seeds at episode {SMOOTHING}) to where agent 2 ends ({:+.2}; \
         agent 3 ends at {:+.2}), that is {:+.2}. Agent 3 gets there in {:.0} episodes and \
         {:.2} M frames on average over its seeds, agent 2 in {:.0} episodes and {:.2} M \
         frames: {:.0} episodes {} and {:.2} M frames {}{}.\n",
        100.0 * LEVEL_FRACTION,
        s.start,
        s.agent2_final,
        s.agent3_final,
        s.level,
        s.agent3_episodes,
        s.agent3_frames / 1e6,
        s.agent2_episodes,
        s.agent2_frames / 1e6,
        (s.agent2_episodes - s.agent3_episodes).abs(),
        sooner_or_later(s.agent3_episodes, s.agent2_episodes),
        (s.agent2_frames - s.agent3_frames).abs() / 1e6,
        sooner_or_later(s.agent3_frames, s.agent2_frames),
        if s.agent2
            .iter()
            .chain(&s.agent3)
            .any(|r| r.episode.is_none())
        {
            " (a seed that never got there counts with its whole run, so its agent's figure is \
             a lower bound)"
        } else {
            ""
        },
    )?;
    writeln!(md, "   | agent | seed | episode | emulator frames |")?;
    writeln!(md, "   |---|---|---|---|")?;
    for (agent, reaches) in [("agent2", &s.agent2), ("agent3", &s.agent3)] {
        for r in reaches {
            let (episode, frames) = match (r.episode, r.total_frames) {
                (Some(e), Some(f)) => (e.to_string(), f.to_string()),
                _ => (
                    format!("not by {}", r.last_episode),
                    format!("not by {}", r.last_total_frames),
                ),
            };
            writeln!(md, "   | {agent} | {} | {episode} | {frames} |", r.seed)?;
        }
    }
    writeln!(md)?;
    Ok(())
}

/// Whether agent 3's `agent3` (episodes or frames) came sooner than agent 2's `agent2`.
fn sooner_or_later(agent3: f64, agent2: f64) -> &'static str {
    if agent3 <= agent2 {
        "sooner"
    } else {
        "later"
    }
}

/// The variance of `metric` over all of `agent`'s seeds' episodes, and each seed's.
fn variances(agent: &SweepAgent, metric: &str) -> (f64, Vec<f64>) {
    let per_seed: Vec<Vec<f64>> = agent
        .seeds
        .iter()
        .map(|(_, r)| metric_values(r, metric))
        .collect();
    let pooled = summarize(&per_seed.concat()).variance;
    (
        pooled,
        per_seed.iter().map(|v| summarize(v).variance).collect(),
    )
}

/// The lowest and highest of `f(seed of agent 3, seed of agent 2)` over every pair.
fn pair_range(seeds2: &[f64], seeds3: &[f64], f: impl Fn(f64, f64) -> f64) -> Interval {
    let values: Vec<f64> = seeds3
        .iter()
        .flat_map(|v3| seeds2.iter().map(|v2| f(*v3, *v2)).collect::<Vec<_>>())
        .collect();
    Interval {
        low: values.iter().copied().fold(f64::INFINITY, f64::min),
        high: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    }
}

fn lower_variance(agent2: &SweepAgent, agent3: &SweepAgent) -> LowerVariance {
    let (loss2, loss2_seeds) = variances(agent2, "loss");
    let (loss3, loss3_seeds) = variances(agent3, "loss");
    let (reward2, reward2_seeds) = variances(agent2, "total reward");
    let (reward3, reward3_seeds) = variances(agent3, "total reward");
    let loss_ratio = loss3 / loss2;
    let reward_reduction = 1.0 - reward3 / reward2;
    LowerVariance {
        agent2_loss: loss2,
        agent3_loss: loss3,
        loss_ratio,
        paper_loss_ratio: PAPER_AGENT3_VARIANCE.0 / PAPER_AGENT2_VARIANCE.0,
        loss_ratio_seeds: pair_range(&loss2_seeds, &loss3_seeds, |v3, v2| v3 / v2),
        agent2_reward: reward2,
        agent3_reward: reward3,
        reward_reduction,
        paper_reward_reduction: 1.0 - PAPER_AGENT3_VARIANCE.1 / PAPER_AGENT2_VARIANCE.1,
        reward_ratio_seeds: pair_range(&reward2_seeds, &reward3_seeds, |v3, v2| v3 / v2),
        loss_holds: loss_ratio < SMALL_FRACTION,
        reward_holds: reward_reduction > 0.0,
    }
}

fn write_lower_variance(md: &mut String, v: &LowerVariance) -> Result<()> {
    let holds = |h: bool| if h { "**Holds**" } else { "**Does not hold**" };
    writeln!(
        md,
        "3. *Agent 3's loss variance is a small fraction of agent 2's* (the paper: {:.2} \
         against {:.2}, {:.2}%). {} (a small fraction: under {:.0}%): {:.2} against {:.2}, \
         {:.2}% (pooled over each agent's seeds' episodes; a seed of agent 3 against a seed of \
         agent 2: {:.2}% to {:.2}%).\n",
        PAPER_AGENT3_VARIANCE.0,
        PAPER_AGENT2_VARIANCE.0,
        100.0 * v.paper_loss_ratio,
        holds(v.loss_holds),
        100.0 * SMALL_FRACTION,
        v.agent3_loss,
        v.agent2_loss,
        100.0 * v.loss_ratio,
        100.0 * v.loss_ratio_seeds.low,
        100.0 * v.loss_ratio_seeds.high,
    )?;
    writeln!(
        md,
        "4. *Agent 3's total-reward variance is smaller than agent 2's* (the paper: {:.2} \
         against {:.2}, {:.1}% smaller). {}: {:.2} against {:.2}, {:.1}% {} (a seed of agent 3 \
         against a seed of agent 2: {:.1}% to {:.1}% of its variance).\n",
        PAPER_AGENT3_VARIANCE.1,
        PAPER_AGENT2_VARIANCE.1,
        100.0 * v.paper_reward_reduction,
        holds(v.reward_holds),
        v.agent3_reward,
        v.agent2_reward,
        100.0 * v.reward_reduction.abs(),
        if v.reward_reduction >= 0.0 {
            "smaller"
        } else {
            "larger"
        },
        100.0 * v.reward_ratio_seeds.low,
        100.0 * v.reward_ratio_seeds.high,
    )?;
    Ok(())
}
