//! A sweep's learning curves: per agent, the mean over its seeds of the total reward (smoothed
//! as the single runs' curves are) with a 95% bootstrap band, against episodes, training time
//! and emulator frames; of the loss against episodes (the paper's Figure 4); and likewise of
//! the mean score of the evaluations during training,
//! against training time and frames.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use serde::Serialize;

use super::curves::{plot_with_bands, Band, Series};
use super::runs::{AgentRun, SweepAgent};
use super::seeds::{
    common_grid, interpolate, mean_band, resample_indices, BOOTSTRAP_SEED, RESAMPLES,
};
use super::statistics::smooth;
use crate::files::write_atomically;
use crate::metrics::{EpisodeRecord, EvaluationRecord};

/// The file of the curves' numbers (grid, mean and band of every figure and agent).
pub(super) const CURVES_FILE: &str = "sweep_curves.json";

/// Points of the grid the seeds are interpolated onto.
pub(super) const GRID_POINTS: usize = 500;
/// Episodes the total reward is smoothed over, as in the single runs' curves.
const SMOOTHING: usize = 100;

/// An x axis: the file's stem, the axis label, what the figure shows, the x of an episode and
/// how an x is written; and the file of the score's figure on it with the x of an evaluation
/// (none against episodes, as for a single run).
struct Axis {
    file: &'static str,
    label: &'static str,
    what: &'static str,
    x: fn(&EpisodeRecord) -> f64,
    show: fn(f64) -> String,
    score: Option<(&'static str, EvaluationX)>,
}

/// The x of an evaluation during training on an axis.
type EvaluationX = fn(&EvaluationRecord) -> f64;

const AXES: [Axis; 3] = [
    Axis {
        file: "total_reward",
        label: "episode",
        what: "Against episodes",
        x: |m| m.episode as f64,
        show: |x| format!("episode {x:.0}"),
        score: None,
    },
    Axis {
        file: "total_reward_by_time",
        label: "training time (minutes)",
        what: "Against training time",
        x: |m| m.wall_clock_s / 60.0,
        show: |x| format!("{x:.1} min"),
        score: Some(("score_by_time", |e: &EvaluationRecord| {
            e.wall_clock_s / 60.0
        })),
    },
    Axis {
        file: "total_reward_by_frames",
        label: "emulator frames (millions)",
        what: "Against emulator frames",
        x: |m| m.total_frames as f64 / 1e6,
        show: |x| format!("{x:.2} M frames"),
        score: Some(("score_by_frames", |e: &EvaluationRecord| {
            e.total_frames as f64 / 1e6
        })),
    },
];

/// An agent's curve on one axis: the mean over seeds at each grid point, its band, and the
/// seed whose curve ends first, with where it ends.
struct AgentCurve {
    line: Vec<(f64, f64)>,
    band: Band,
    shortest_seed: u64,
    end: f64,
}

/// One figure across seeds: its file, what it shows (in the report's words), its y label, and
/// why an agent may have no curve in it.
struct Figure<'a> {
    file: &'static str,
    axis: &'a Axis,
    what: String,
    quantity: &'static str,
    y_label: &'static str,
    no_curve: &'static str,
}

/// Writes the curves of every agent across its seeds, and says where each grid ends.
pub(super) fn write_curves(md: &mut String, agents: &[SweepAgent], out: &Path) -> Result<()> {
    writeln!(md, "## Learning curves across seeds\n")?;
    writeln!(
        md,
        "Each seed's total reward per episode is smoothed over {SMOOTHING} episodes (as for a \
         single run) and interpolated linearly onto {GRID_POINTS} evenly spaced points, from \
         where the last of the agent's seeds starts to where the first ends: the grid stops \
         where the agent's shortest seed ends. The line is the mean over the seeds; the band \
         is the 95% percentile bootstrap interval of that mean ({RESAMPLES} resamples of the \
         seeds with replacement, the same at every point; the 2.5% and 97.5% quantiles of the \
         resamples' means). The numbers are in `{CURVES_FILE}`.\n"
    )?;
    let names: Vec<&str> = agents.iter().map(|a| a.name.as_str()).collect();
    let title = format!(
        "Total reward, smoothed over {SMOOTHING} episodes, mean over seeds ({})",
        names.join(", ")
    );
    let mut saved = Vec::new();
    for axis in &AXES {
        let figure = Figure {
            file: axis.file,
            axis,
            what: axis.what.to_string(),
            quantity: "total reward",
            y_label: "total reward (agent points - computer points)",
            no_curve: "its seeds do not overlap",
        };
        let curves = agents
            .iter()
            .map(|a| episode_curve(a, axis.x, |m| m.total_reward as f64))
            .collect();
        write_figure(md, &figure, agents, curves, (&title, out), &mut saved)?;
    }
    // The paper's Figure 4: the loss, whose spread the baseline is meant to shrink.
    let figure = Figure {
        file: "loss",
        axis: &AXES[0],
        what: "The loss against episodes (Figure 4)".to_string(),
        quantity: "loss",
        y_label: "loss",
        no_curve: "its seeds do not overlap",
    };
    let title = format!(
        "Loss, smoothed over {SMOOTHING} episodes, mean over seeds ({})",
        names.join(", ")
    );
    let curves = agents
        .iter()
        .map(|a| episode_curve(a, AXES[0].x, |m| m.loss as f64))
        .collect();
    write_figure(md, &figure, agents, curves, (&title, out), &mut saved)?;
    write_score_curves(md, agents, out, &mut saved)?;
    let path = out.join(CURVES_FILE);
    write_atomically(&path, serde_json::to_string(&saved)?.as_bytes())
}

/// The mean score of the evaluations during training (sampled actions) across seeds, against
/// training time and emulator frames, if any seed made evaluations.
fn write_score_curves<'a>(
    md: &mut String,
    agents: &'a [SweepAgent],
    out: &Path,
    saved: &mut Vec<SavedCurve<'a>>,
) -> Result<()> {
    let evaluated = |run: &AgentRun| run.evaluations.iter().any(|e| e.actions == "sampled");
    if !agents
        .iter()
        .any(|a| a.seeds.iter().any(|(_, r)| evaluated(r)))
    {
        return Ok(());
    }
    writeln!(md, "## Score during training across seeds\n")?;
    writeln!(
        md,
        "Each seed's evaluations during training (`eval_every`, actions sampled from the \
         policy) give its mean score, points for minus points against, at each evaluation; \
         these are interpolated linearly onto {GRID_POINTS} points, from the latest of the \
         seeds' first evaluations to the earliest of their last ones. The line is the mean over \
         the seeds, the band its 95% percentile bootstrap interval, as for the reward.\n"
    )?;
    let names: Vec<&str> = agents.iter().map(|a| a.name.as_str()).collect();
    let title = format!(
        "Mean score of the evaluations during training, mean over seeds ({})",
        names.join(", ")
    );
    for axis in &AXES {
        let Some((file, x)) = axis.score else {
            continue;
        };
        let figure = Figure {
            file,
            axis,
            what: format!("Score {}", axis.what.to_lowercase()),
            quantity: "score",
            y_label: "mean score (points for - points against)",
            no_curve: "a seed made no evaluation, or their evaluations do not overlap",
        };
        let curves = agents.iter().map(|a| score_curve(a, x)).collect();
        write_figure(md, &figure, agents, curves, (&title, out), saved)?;
    }
    Ok(())
}

/// One figure's curves as `sweep_curves.json` holds them.
#[derive(Serialize)]
struct SavedCurve<'a> {
    figure: &'static str,
    agent: &'a str,
    seeds: usize,
    x: Vec<f64>,
    mean: Vec<f64>,
    low: Vec<f64>,
    high: Vec<f64>,
}

/// The figure of every agent's curve (`curves`, in the order of `agents`), titled `title`,
/// into `out`; the curves are added to `saved`.
fn write_figure<'a>(
    md: &mut String,
    figure: &Figure,
    agents: &'a [SweepAgent],
    curves: Vec<Option<AgentCurve>>,
    (title, out): (&str, &Path),
    saved: &mut Vec<SavedCurve<'a>>,
) -> Result<()> {
    let mut series: Series = Vec::new();
    let mut bands = Vec::new();
    let mut ends = Vec::new();
    for (agent, curve) in agents.iter().zip(curves) {
        let Some(curve) = curve else {
            ends.push(format!("nowhere for {} ({})", agent.name, figure.no_curve));
            continue;
        };
        let seeds = agent.seeds.len();
        ends.push(format!(
            "at {} for {} (where seed-{} ends)",
            (figure.axis.show)(curve.end),
            agent.name,
            curve.shortest_seed
        ));
        saved.push(SavedCurve {
            figure: figure.file,
            agent: &agent.name,
            seeds,
            x: curve.line.iter().map(|p| p.0).collect(),
            mean: curve.line.iter().map(|p| p.1).collect(),
            low: curve.band.iter().map(|b| b.1).collect(),
            high: curve.band.iter().map(|b| b.2).collect(),
        });
        let plural = if seeds == 1 { "" } else { "s" };
        series.push((format!("{} ({seeds} seed{plural})", agent.name), curve.line));
        bands.push(curve.band);
    }
    writeln!(md, "{}: the grid ends {}.\n", figure.what, ends.join(", "))?;
    if series.is_empty() {
        return Ok(());
    }
    let labels = (figure.axis.label, figure.y_label);
    plot_with_bands(&out.join(figure.file), title, labels, &series, &bands)?;
    writeln!(
        md,
        "![{} across seeds, {}]({file}.png) ([SVG]({file}.svg))\n",
        figure.quantity,
        figure.axis.what.to_lowercase(),
        file = figure.file
    )?;
    Ok(())
}

/// A seed's `y` per episode (the total reward, the loss) smoothed, against `x`.
fn smoothed(
    run: &AgentRun,
    x: fn(&EpisodeRecord) -> f64,
    y: fn(&EpisodeRecord) -> f64,
) -> Vec<(f64, f64)> {
    let values: Vec<f64> = run.metrics.iter().map(y).collect();
    smooth(&values, SMOOTHING)
        .into_iter()
        .zip(&run.metrics)
        .map(|(v, m)| (x(m), v))
        .collect()
}

/// `agent`'s mean over its seeds of `y` per episode against `x`, or None if its seeds do not
/// overlap.
fn episode_curve(
    agent: &SweepAgent,
    x: fn(&EpisodeRecord) -> f64,
    y: fn(&EpisodeRecord) -> f64,
) -> Option<AgentCurve> {
    let curves = agent
        .seeds
        .iter()
        .map(|(_, run)| smoothed(run, x, y))
        .collect();
    mean_curve(agent, curves)
}

/// `agent`'s mean score over its seeds' evaluations (sampled actions) against `x`, or None
/// if a seed made none or their evaluations do not overlap.
fn score_curve(agent: &SweepAgent, x: EvaluationX) -> Option<AgentCurve> {
    let curves = agent
        .seeds
        .iter()
        .map(|(_, run)| {
            run.evaluations
                .iter()
                .filter(|e| e.actions == "sampled")
                .map(|e| (x(e), e.mean_score))
                .collect()
        })
        .collect();
    mean_curve(agent, curves)
}

/// The mean over `agent`'s seeds of their `curves` (one per seed, in its order), on the grid
/// where all of them have values, with its bootstrap band; None if they do not overlap.
fn mean_curve(agent: &SweepAgent, curves: Vec<Vec<(f64, f64)>>) -> Option<AgentCurve> {
    let slices: Vec<&[(f64, f64)]> = curves.iter().map(Vec::as_slice).collect();
    let grid = common_grid(&slices, GRID_POINTS)?;
    let at_grid = curves
        .iter()
        .map(|c| grid.iter().map(|&g| interpolate(c, g)).collect())
        .collect::<Option<Vec<Vec<f64>>>>()?;
    let resamples = resample_indices(curves.len(), RESAMPLES, BOOTSTRAP_SEED);
    let mean = mean_band(&at_grid, &resamples);
    let (shortest_seed, end) = agent
        .seeds
        .iter()
        .zip(&curves)
        .map(|((seed, _), c)| (*seed, c.last().map_or(0.0, |p| p.0)))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    Some(AgentCurve {
        line: grid.iter().zip(&mean).map(|(&g, (m, _))| (g, *m)).collect(),
        band: grid
            .iter()
            .zip(&mean)
            .map(|(&g, (_, i))| (g, i.low, i.high))
            .collect(),
        shortest_seed,
        end,
    })
}
