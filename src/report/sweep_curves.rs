//! A sweep's learning curves: per agent, the mean over its seeds of the total reward (smoothed
//! as the single runs' curves are) with a 95% bootstrap band, against episodes, training time
//! and emulator frames.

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
use crate::metrics::EpisodeRecord;

/// The file of the curves' numbers (grid, mean and band of every figure and agent).
pub(super) const CURVES_FILE: &str = "sweep_curves.json";

/// Points of the grid the seeds are interpolated onto.
pub(super) const GRID_POINTS: usize = 500;
/// Episodes the total reward is smoothed over, as in the single runs' curves.
const SMOOTHING: usize = 100;

/// An x axis: the file's stem, the axis label, what the figure shows, the x of an episode and
/// how an x is written.
struct Axis {
    file: &'static str,
    label: &'static str,
    what: &'static str,
    x: fn(&EpisodeRecord) -> f64,
    show: fn(f64) -> String,
}

const AXES: [Axis; 3] = [
    Axis {
        file: "total_reward",
        label: "episode",
        what: "Against episodes",
        x: |m| m.episode as f64,
        show: |x| format!("episode {x:.0}"),
    },
    Axis {
        file: "total_reward_by_time",
        label: "training time (minutes)",
        what: "Against training time",
        x: |m| m.wall_clock_s / 60.0,
        show: |x| format!("{x:.1} min"),
    },
    Axis {
        file: "total_reward_by_frames",
        label: "emulator frames (millions)",
        what: "Against emulator frames",
        x: |m| m.total_frames as f64 / 1e6,
        show: |x| format!("{x:.2} M frames"),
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
        write_axis(md, axis, agents, (&title, out), &mut saved)?;
    }
    let path = out.join(CURVES_FILE);
    write_atomically(&path, serde_json::to_string(&saved)?.as_bytes())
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

/// The figure of every agent's curve against `axis`, titled `title`, into `out`; the curves
/// are added to `saved`.
fn write_axis<'a>(
    md: &mut String,
    axis: &Axis,
    agents: &'a [SweepAgent],
    (title, out): (&str, &Path),
    saved: &mut Vec<SavedCurve<'a>>,
) -> Result<()> {
    let mut series: Series = Vec::new();
    let mut bands = Vec::new();
    let mut ends = Vec::new();
    for agent in agents {
        let Some(curve) = agent_curve(agent, axis.x) else {
            ends.push(format!(
                "nowhere for {} (its seeds do not overlap)",
                agent.name
            ));
            continue;
        };
        let seeds = agent.seeds.len();
        ends.push(format!(
            "at {} for {} (where seed-{} ends)",
            (axis.show)(curve.end),
            agent.name,
            curve.shortest_seed
        ));
        saved.push(SavedCurve {
            figure: axis.file,
            agent: &agent.name,
            seeds,
            x: curve.line.iter().map(|p| p.0).collect(),
            mean: curve.line.iter().map(|p| p.1).collect(),
            low: curve.band.iter().map(|b| b.1).collect(),
            high: curve.band.iter().map(|b| b.2).collect(),
        });
        series.push((format!("{} ({seeds} seeds)", agent.name), curve.line));
        bands.push(curve.band);
    }
    writeln!(md, "{}: the grid ends {}.\n", axis.what, ends.join(", "))?;
    if series.is_empty() {
        return Ok(());
    }
    let labels = (axis.label, "total reward (agent points - computer points)");
    plot_with_bands(&out.join(axis.file), title, labels, &series, &bands)?;
    writeln!(
        md,
        "![total reward across seeds, {}]({file}.png) ([SVG]({file}.svg))\n",
        axis.what.to_lowercase(),
        file = axis.file
    )?;
    Ok(())
}

/// Each seed's total reward smoothed, against `x`.
fn smoothed_reward(run: &AgentRun, x: fn(&EpisodeRecord) -> f64) -> Vec<(f64, f64)> {
    let rewards: Vec<f64> = run.metrics.iter().map(|m| m.total_reward as f64).collect();
    smooth(&rewards, SMOOTHING)
        .into_iter()
        .zip(&run.metrics)
        .map(|(v, m)| (x(m), v))
        .collect()
}

/// `agent`'s mean curve over its seeds against `x`, or None if its seeds do not overlap.
fn agent_curve(agent: &SweepAgent, x: fn(&EpisodeRecord) -> f64) -> Option<AgentCurve> {
    let curves: Vec<Vec<(f64, f64)>> = agent
        .seeds
        .iter()
        .map(|(_, run)| smoothed_reward(run, x))
        .collect();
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
