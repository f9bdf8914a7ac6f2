//! The curves: total reward and loss per episode (the paper's Figures 2, 4 and 5), and the win
//! rate and mean score of the evaluations made during training, as PNG and SVG.

use crate::files::write_through;
use std::fmt::Write as _;
use std::ops::Range;
use std::path::Path;

use anyhow::{Context, Result};
use plotters::prelude::*;

use super::runs::AgentRun;
use super::statistics::smooth;
use crate::metrics::{EpisodeRecord, EvaluationRecord};

const WIDTH: u32 = 1000;
const HEIGHT: u32 = 600;
const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Curves to draw: a name for the legend and its (x, y) points.
pub(super) type Series = Vec<(String, Vec<(f64, f64)>)>;

/// A band under a curve: (x, low, high) at each of its points.
pub(super) type Band = Vec<(f64, f64, f64)>;

/// Registers the embedded font, so that no system font is needed to draw text.
pub(super) fn register_font() -> Result<()> {
    // plotters' error says nothing more than that the font is not valid.
    plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
        .ok()
        .context("the embedded font could not be loaded")
}

/// Total reward and loss against episodes (Figures 2, 4, 5), and the reward against wall-clock
/// time and emulator frames, the axes on which configurations compare fairly.
pub(super) fn write_learning_curves(md: &mut String, runs: &[AgentRun], out: &Path) -> Result<()> {
    let agents = agent_names(runs);
    let reward = |m: &EpisodeRecord| m.total_reward as f64;
    let reward_title = format!("Total reward per episode, smoothed over 100 episodes ({agents})");
    const REWARD_AXIS: &str = "total reward (agent points - computer points)";
    let curves: [(&str, &str, &str, Series); 4] = [
        (
            "total_reward",
            &reward_title,
            "episode",
            smoothed(runs, |m| m.episode as f64, reward),
        ),
        (
            "total_reward_by_time",
            &reward_title,
            "training time (minutes)",
            smoothed(runs, |m| m.wall_clock_s / 60.0, reward),
        ),
        (
            "total_reward_by_frames",
            &reward_title,
            "emulator frames (millions)",
            smoothed(runs, |m| m.total_frames as f64 / 1e6, reward),
        ),
        (
            "loss",
            &format!("Loss per episode, smoothed over 100 episodes ({agents})"),
            "episode",
            smoothed(runs, |m| m.episode as f64, |m| m.loss as f64),
        ),
    ];
    for (file, title, x_label, series) in &curves {
        let y_label = if *file == "loss" { "loss" } else { REWARD_AXIS };
        plot(&out.join(file), title, (x_label, y_label), series)?;
    }
    writeln!(md, "\n## Learning curves\n")?;
    writeln!(
        md,
        "Total reward per episode (the paper's Figures 2 and 5) and the loss (its Figure 4), each \
         smoothed over 100 episodes. The reward is also drawn against training time and emulator \
         frames, on which agents whose episodes differ in length compare fairly.\n"
    )?;
    for (file, what) in [
        ("total_reward", "total reward"),
        ("total_reward_by_time", "total reward against training time"),
        (
            "total_reward_by_frames",
            "total reward against emulator frames",
        ),
        ("loss", "loss"),
    ] {
        writeln!(md, "![{what}]({file}.png) ([SVG]({file}.svg))\n")?;
    }
    Ok(())
}

/// The win rate and the mean score of the evaluations made during training against training
/// time and emulator frames, if any run made evaluations.
pub(super) fn write_training_evaluations(
    md: &mut String,
    runs: &[AgentRun],
    out: &Path,
) -> Result<()> {
    if runs.iter().all(|r| r.evaluations.is_empty()) {
        return Ok(());
    }
    let agents = agent_names(runs);
    let win_rate_title = format!("Win rate of the evaluations during training ({agents})");
    let score_title = format!("Mean score of the evaluations during training ({agents})");
    const SCORE_AXIS: &str = "mean score (points for - points against)";
    type X = fn(&EvaluationRecord) -> f64;
    let by_time = ("training time (minutes)", time_of as X);
    let by_frames = ("emulator frames (millions)", frames_of as X);
    for (file, (x_label, x)) in [
        ("win_rate_by_time", by_time),
        ("win_rate_by_frames", by_frames),
    ] {
        let labels = (x_label, "games won (%)");
        plot(
            &out.join(file),
            &win_rate_title,
            labels,
            &win_rates(runs, x),
        )?;
    }
    for (file, (x_label, x)) in [("score_by_time", by_time), ("score_by_frames", by_frames)] {
        let (series, bands) = scores(runs, x);
        let labels = (x_label, SCORE_AXIS);
        plot_with_bands(&out.join(file), &score_title, labels, &series, &bands)?;
    }
    writeln!(md, "## Win rate and score during training\n")?;
    writeln!(
        md,
        "The evaluations made while training (`eval_every`), each of a few whole games with \
         actions sampled from the policy (as the paper evaluates) and with the most likely \
         action (greedy). The score is the mean over the games of points for minus points \
         against; its band is the 95% Student-t interval over the games (none for rows of \
         `evaluations.csv` written before the interval was recorded).\n"
    )?;
    for (file, what) in [
        ("win_rate_by_time", "win rate against training time"),
        ("win_rate_by_frames", "win rate against emulator frames"),
        ("score_by_time", "score against training time"),
        ("score_by_frames", "score against emulator frames"),
    ] {
        writeln!(md, "![{what}]({file}.png) ([SVG]({file}.svg))\n")?;
    }
    Ok(())
}

fn time_of(e: &EvaluationRecord) -> f64 {
    e.wall_clock_s / 60.0
}

fn frames_of(e: &EvaluationRecord) -> f64 {
    e.total_frames as f64 / 1e6
}

fn agent_names(runs: &[AgentRun]) -> String {
    let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
    names.join(", ")
}

/// A curve per run: `y` of each episode smoothed over 100 episodes, against `x`.
fn smoothed(
    runs: &[AgentRun],
    x: fn(&EpisodeRecord) -> f64,
    y: fn(&EpisodeRecord) -> f64,
) -> Series {
    runs.iter()
        .map(|r| {
            let values: Vec<f64> = r.metrics.iter().map(y).collect();
            let points = smooth(&values, 100)
                .into_iter()
                .zip(&r.metrics)
                .map(|(v, m)| (x(m), v))
                .collect();
            (r.name.clone(), points)
        })
        .collect()
}

/// The evaluations of each run and way of choosing actions that has any: a legend name and
/// its rows.
fn evaluated(runs: &[AgentRun]) -> Vec<(String, Vec<&EvaluationRecord>)> {
    let mut kinds = Vec::new();
    for run in runs {
        for actions in ["sampled", "greedy"] {
            let rows: Vec<&EvaluationRecord> = run
                .evaluations
                .iter()
                .filter(|e| e.actions == actions)
                .collect();
            if !rows.is_empty() {
                kinds.push((format!("{} ({actions})", run.name), rows));
            }
        }
    }
    kinds
}

/// A curve per run and way of choosing actions that was evaluated: the win rate in percent
/// against `x`.
fn win_rates(runs: &[AgentRun], x: fn(&EvaluationRecord) -> f64) -> Series {
    evaluated(runs)
        .into_iter()
        .map(|(name, rows)| {
            let points: Vec<(f64, f64)> = rows.iter().map(|e| (x(e), 100.0 * e.win_rate)).collect();
            (name, points)
        })
        .collect()
}

/// A curve per run and way of choosing actions that was evaluated: the mean score against
/// `x`, over the band of its intervals (empty where a row has none, so that no band is drawn
/// with gaps).
fn scores(runs: &[AgentRun], x: fn(&EvaluationRecord) -> f64) -> (Series, Vec<Band>) {
    evaluated(runs)
        .into_iter()
        .map(|(name, rows)| {
            let points: Vec<(f64, f64)> = rows.iter().map(|e| (x(e), e.mean_score)).collect();
            let band = rows
                .iter()
                .map(|e| Some((x(e), e.mean_score_low?, e.mean_score_high?)))
                .collect::<Option<Band>>()
                .unwrap_or_default();
            ((name, points), band)
        })
        .unzip()
}

/// Writes `stem.png` and `stem.svg` of the smoothed curves.
fn plot(stem: &Path, title: &str, labels: (&str, &str), series: &Series) -> Result<()> {
    plot_with_bands(stem, title, labels, series, &[])
}

/// Writes `stem.png` and `stem.svg` of the curves, each over the band of the same index (if
/// any), shaded in the curve's colour.
pub(super) fn plot_with_bands(
    stem: &Path,
    title: &str,
    labels: (&str, &str),
    series: &Series,
    bands: &[Band],
) -> Result<()> {
    let png = stem.with_extension("png");
    write_through(&png, |tmp| {
        draw_curves(
            BitMapBackend::new(tmp, (WIDTH, HEIGHT)),
            title,
            labels,
            (series, bands),
        )
        .with_context(|| format!("could not draw {}", png.display()))
    })?;
    let svg = stem.with_extension("svg");
    write_through(&svg, |tmp| {
        draw_curves(
            SVGBackend::new(tmp, (WIDTH, HEIGHT)),
            title,
            labels,
            (series, bands),
        )
        .with_context(|| format!("could not draw {}", svg.display()))
    })
}

/// The axes' ranges: x from 0 to the largest x (at least 1), y over all points and bands with
/// a 5% margin (and at least 2 wide).
fn ranges(series: &Series, bands: &[Band]) -> (Range<f64>, Range<f64>) {
    let band_points = bands
        .iter()
        .flatten()
        .flat_map(|&(x, low, high)| [(x, low), (x, high)]);
    let points = series.iter().flat_map(|(_, s)| s.iter().copied());
    let (mut x_max, mut y_min, mut y_max) = (1.0f64, f64::MAX, f64::MIN);
    for (x, y) in points.chain(band_points) {
        x_max = x_max.max(x);
        y_min = y_min.min(y);
        y_max = y_max.max(y);
    }
    if y_min >= y_max {
        (y_min, y_max) = (y_min - 1.0, y_max + 1.0);
    }
    let pad = (y_max - y_min) * 0.05;
    (0.0..x_max, (y_min - pad)..(y_max + pad))
}

fn draw_curves<DB: DrawingBackend>(
    backend: DB,
    title: &str,
    (x_label, y_label): (&str, &str),
    (series, bands): (&Series, &[Band]),
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let root = backend.into_drawing_area();
    root.fill(&WHITE)?;
    let (x_range, y_range) = ranges(series, bands);
    let x_max = x_range.end;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 26))
        .margin(15)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(x_range, y_range)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .x_label_formatter(&|x| {
            if x_max < 10.0 {
                format!("{x:.1}")
            } else {
                format!("{x:.0}")
            }
        })
        .y_desc(y_label)
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()?;
    for (i, band) in bands.iter().enumerate() {
        if band.is_empty() {
            continue;
        }
        let colour = COLOURS[i % COLOURS.len()];
        // The high edge forwards, then the low edge back.
        let outline = band.iter().map(|&(x, _, high)| (x, high));
        let outline = outline.chain(band.iter().rev().map(|&(x, low, _)| (x, low)));
        chart.draw_series(std::iter::once(Polygon::new(
            outline.collect::<Vec<_>>(),
            colour.mix(0.2).filled(),
        )))?;
    }
    for (i, (name, points)) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                points.iter().copied(),
                colour.stroke_width(2),
            ))?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 18))
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    root.present()?;
    Ok(())
}
