//! `report`: the paper's results regenerated from a user's own runs: Table I, the reward and
//! loss curves (Figures 2, 4, 5), the first-layer weight images (Figure 3) and the win rates,
//! with the paper's numbers beside them in `report.md`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use model::{Policy, PolicySnapshot};
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::backend::{self, Compute};
use crate::config::TrainingConfig;
use crate::eval::{evaluate, Evaluation, GameRules};
use crate::metrics::{read_metrics, read_rows, EpisodeRecord, EvaluationRecord};
use crate::rollout::ActionChoice;
use crate::run_dir::{CONFIG_FILE, EVALUATIONS_FILE, METRICS_FILE, MODEL_STEM};
use model::PolicyConfig;

/// Mean, sample variance (dividing by n - 1, as the paper), standard deviation and standard
/// error of the mean (std / sqrt(n)) of a series.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    pub n: usize,
    pub mean: f64,
    pub variance: f64,
    pub std: f64,
    pub sem: f64,
}

pub fn summarize(values: &[f64]) -> Summary {
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n.max(1) as f64;
    let variance = if n > 1 {
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64
    } else {
        0.0
    };
    let std = variance.sqrt();
    Summary {
        n,
        mean,
        variance,
        std,
        sem: std / (n.max(1) as f64).sqrt(),
    }
}

/// The trailing mean over `window` values (over fewer at the start), as the paper's curves.
pub fn smooth(values: &[f64], window: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(values.len());
    let mut sum = 0.0;
    for (i, v) in values.iter().enumerate() {
        sum += v;
        if i >= window {
            sum -= values[i - window];
        }
        out.push(sum / (i + 1).min(window) as f64);
    }
    out
}

/// How much spatial structure a weight image has: the correlation of each weight with its
/// right and lower neighbours (0 for noise such as the initial weights, towards 1 for smooth
/// shapes).
pub fn structure(image: &[f32], side: usize) -> f64 {
    let mean = image.iter().map(|&w| w as f64).sum::<f64>() / image.len() as f64;
    let at = |r: usize, c: usize| image[r * side + c] as f64 - mean;
    let variance: f64 = image.iter().map(|&w| (w as f64 - mean).powi(2)).sum();
    if variance == 0.0 {
        return 0.0;
    }
    let mut products = 0.0;
    let mut pairs = 0usize;
    for r in 0..side {
        for c in 0..side {
            if c + 1 < side {
                products += at(r, c) * at(r, c + 1);
                pairs += 1;
            }
            if r + 1 < side {
                products += at(r, c) * at(r + 1, c);
                pairs += 1;
            }
        }
    }
    (products / pairs as f64) / (variance / image.len() as f64)
}

/// One agent's run, as the report reads it.
struct AgentRun {
    name: String,
    dir: PathBuf,
    metrics: Vec<EpisodeRecord>,
    /// Evaluations made during training (empty if the run made none).
    evaluations: Vec<EvaluationRecord>,
}

/// The paper's Table I: (agent, loss mean, variance, std, SEM, reward mean, variance, std, SEM).
const PAPER_TABLE_I: [(&str, [f64; 4], [f64; 4]); 3] = [
    (
        "agent1",
        [-130.51, 64041.91, 253.07, 1.79],
        [-3.95, 21.45, 4.63, 0.03],
    ),
    (
        "agent2",
        [-231.95, 165097.00, 406.32, 2.87],
        [-3.54, 119.93, 10.95, 0.08],
    ),
    (
        "agent3",
        [-9.52, 263.11, 16.22, 0.11],
        [0.19, 80.65, 8.98, 0.06],
    ),
];

/// The paper's agents table: (agent, train time, win rate, emulator frames).
const PAPER_AGENTS: [(&str, &str, &str, u64); 4] = [
    ("agent1", "12 h 29 min", "~28%", 79_861_221),
    ("agent2", "38 h", "~95%", 335_928_545),
    ("agent3", "35 h", "~95%", 367_556_707),
    ("agent4", "109 h", "~62%", 506_007_959),
];

/// Options of `report`.
pub struct ReportOptions {
    /// Games per agent for the win rate, when no evaluation is saved.
    pub games: u64,
    pub seed: u64,
    pub threads: usize,
    /// Evaluate again even if an evaluation of the current model is saved.
    pub fresh_eval: bool,
}

/// The runs under `target`: an experiment name (`artifacts/NAME`), a folder of runs, or a run.
fn find_runs(target: &str) -> Result<(PathBuf, Vec<AgentRun>)> {
    let path = PathBuf::from(target);
    let root = if path.is_dir() {
        path
    } else {
        let under = Path::new("artifacts").join(target);
        if !under.is_dir() {
            bail!(
                "no runs at '{target}' or {}: give an experiment name that has been trained, \
                 a folder of runs, or a run directory",
                under.display()
            );
        }
        under
    };
    let mut dirs: Vec<PathBuf> = if root.join(METRICS_FILE).is_file() {
        vec![root.clone()]
    } else {
        std::fs::read_dir(&root)
            .with_context(|| format!("could not read {}", root.display()))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.join(METRICS_FILE).is_file())
            .collect()
    };
    dirs.sort();
    if dirs.is_empty() {
        bail!(
            "{} holds no run (no {METRICS_FILE} in it or its folders)",
            root.display()
        );
    }
    let mut runs = Vec::new();
    for dir in dirs {
        let metrics = read_metrics(&dir.join(METRICS_FILE))?;
        if metrics.is_empty() {
            bail!(
                "{} has no complete episode yet",
                dir.join(METRICS_FILE).display()
            );
        }
        let name = dir
            .file_name()
            .map_or("run".into(), |n| n.to_string_lossy().into_owned());
        let evaluations_path = dir.join(EVALUATIONS_FILE);
        let evaluations = if evaluations_path.is_file() {
            read_rows(&evaluations_path)?
        } else {
            Vec::new()
        };
        runs.push(AgentRun {
            name,
            dir,
            metrics,
            evaluations,
        });
    }
    Ok((root, runs))
}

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

/// Registers the embedded font, so that no system font is needed to draw text.
fn register_font() -> Result<()> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
        .map_err(|_| anyhow::anyhow!("the embedded font could not be loaded"))
}

fn draw_curves<DB: DrawingBackend>(
    backend: DB,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let root = backend.into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
    let points = series.iter().flat_map(|(_, s)| s.iter());
    let (mut x_max, mut y_min, mut y_max) = (1.0f64, f64::MAX, f64::MIN);
    for &(x, y) in points {
        x_max = x_max.max(x);
        y_min = y_min.min(y);
        y_max = y_max.max(y);
    }
    if y_min >= y_max {
        (y_min, y_max) = (y_min - 1.0, y_max + 1.0);
    }
    let pad = (y_max - y_min) * 0.05;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 26))
        .margin(15)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..x_max, (y_min - pad)..(y_max + pad))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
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
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    for (i, (name, points)) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                points.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(|e| anyhow::anyhow!("{e}"))?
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
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// Writes `stem.png` and `stem.svg` of the smoothed curves.
fn plot(
    stem: &Path,
    title: &str,
    (x_label, y_label): (&str, &str),
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    let png = stem.with_extension("png");
    draw_curves(
        BitMapBackend::new(&png, (WIDTH, HEIGHT)),
        title,
        x_label,
        y_label,
        series,
    )
    .with_context(|| format!("could not draw {}", png.display()))?;
    let svg = stem.with_extension("svg");
    draw_curves(
        SVGBackend::new(&svg, (WIDTH, HEIGHT)),
        title,
        x_label,
        y_label,
        series,
    )
    .with_context(|| format!("could not draw {}", svg.display()))?;
    Ok(())
}

/// Side of the weight images, and how much they are scaled up.
const SIDE: usize = 80;
const SCALE: u32 = 4;

/// A weight image in gray: zero is mid-gray, the largest positive weight white, the most
/// negative black (one scale for both signs, so that the sign reads at a glance).
fn weight_image(weights: &[f32], scale: u32) -> image::GrayImage {
    let max = weights
        .iter()
        .fold(0f32, |m, w| m.max(w.abs()))
        .max(f32::MIN_POSITIVE);
    let side = SIDE as u32;
    image::GrayImage::from_fn(side * scale, side * scale, |x, y| {
        let w = weights[((y / scale) * side + x / scale) as usize];
        image::Luma([(127.5 + 127.5 * w / max).round().clamp(0.0, 255.0) as u8])
    })
}

/// Every hidden unit's weights in a grid, `columns` wide, 2-pixel gaps.
fn weight_grid(snapshot: &PolicySnapshot, columns: usize) -> image::GrayImage {
    let n = snapshot.hidden_size();
    let rows = n.div_ceil(columns);
    let cell = SIDE as u32 + 2;
    let mut grid = image::GrayImage::from_pixel(
        columns as u32 * cell,
        rows as u32 * cell,
        image::Luma([255]),
    );
    for j in 0..n {
        let tile = weight_image(&snapshot.input_weights(j), 1);
        let (x, y) = (
            (j % columns) as u32 * cell + 1,
            (j / columns) as u32 * cell + 1,
        );
        image::imageops::replace(&mut grid, &tile, x as i64, y as i64);
    }
    grid
}

/// The evaluation saved beside a run, if it is of the run's current model.
#[derive(Serialize, Deserialize)]
struct SavedEvaluation {
    model_modified_s: u64,
    games: u64,
    seed: u64,
    wins: u64,
    losses: u64,
    win_rate: f64,
    win_rate_low: f64,
    win_rate_high: f64,
    mean_points_for: f64,
    mean_points_against: f64,
}

fn model_modified_s(dir: &Path) -> u64 {
    std::fs::metadata(dir.join(format!("{MODEL_STEM}.mpk")))
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_secs())
}

fn win_rate(
    run: &AgentRun,
    policy: &PolicySnapshot,
    options: &ReportOptions,
) -> Result<SavedEvaluation> {
    let path = run.dir.join("eval.json");
    let modified = model_modified_s(&run.dir);
    if !options.fresh_eval {
        if let Some(saved) = std::fs::read_to_string(&path)
            .ok()
            .and_then(|s| serde_json::from_str::<SavedEvaluation>(&s).ok())
        {
            if saved.model_modified_s == modified
                && saved.games == options.games
                && saved.seed == options.seed
            {
                return Ok(saved);
            }
        }
    }
    eprintln!(
        "report: evaluating {} over {} games",
        run.name, options.games
    );
    let e: Evaluation = evaluate(
        policy,
        GameRules::of_model(&run.dir)?.map_or_else(GameRules::default, |(rules, _)| rules),
        options.games,
        options.seed,
        ActionChoice::Sample,
        options.threads,
    )?;
    let saved = SavedEvaluation {
        model_modified_s: modified,
        games: e.games,
        seed: options.seed,
        wins: e.wins,
        losses: e.losses,
        win_rate: e.win_rate,
        win_rate_low: e.win_rate_low,
        win_rate_high: e.win_rate_high,
        mean_points_for: e.mean_points_for,
        mean_points_against: e.mean_points_against,
    };
    std::fs::write(&path, serde_json::to_string_pretty(&saved)?)
        .with_context(|| format!("could not write {}", path.display()))?;
    Ok(saved)
}

/// Training times at which the progress table looks at every run: those up to the longest run.
fn progress_minutes(longest_s: f64) -> Vec<f64> {
    let marks = [
        5.0, 10.0, 15.0, 20.0, 30.0, 45.0, 60.0, 90.0, 120.0, 180.0, 240.0,
    ];
    let mut minutes: Vec<f64> = marks
        .into_iter()
        .take_while(|&m| m * 60.0 <= longest_s)
        .collect();
    let mut hour = 360.0;
    while hour * 60.0 <= longest_s {
        minutes.push(hour);
        hour += 120.0;
    }
    minutes
}

/// How far each run had got after the same training times: episodes, frames, the mean total
/// reward of the last 100 episodes before then, and the latest evaluation before then.
fn write_progress_table(md: &mut String, runs: &[AgentRun]) -> Result<()> {
    let longest = runs
        .iter()
        .filter_map(|r| r.metrics.last())
        .map(|m| m.wall_clock_s)
        .fold(0.0, f64::max);
    let minutes = progress_minutes(longest);
    if minutes.is_empty() {
        return Ok(());
    }
    writeln!(md, "## Progress against training time\n")?;
    writeln!(
        md,
        "Each run as it stood after the same training time: episodes and emulator frames so \
         far, the mean total reward of the last 100 episodes, and the win rate of the latest \
         evaluation during training (sampled actions; games in brackets).\n"
    )?;
    writeln!(
        md,
        "| time | agent | episodes | frames | total reward (last 100) | win rate (latest eval) |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    for &m in &minutes {
        let t = m * 60.0;
        for run in runs {
            let done = run.metrics.partition_point(|r| r.wall_clock_s <= t);
            let stopped =
                done == run.metrics.len() && run.metrics[done - 1].wall_clock_s < t - 60.0;
            if done == 0 || stopped {
                // Not started yet, or stopped more than a minute before this time.
                writeln!(md, "| {} | {} | - | - | - | - |", hours(t), run.name)?;
                continue;
            }
            let last = &run.metrics[done - 1];
            let window = &run.metrics[done.saturating_sub(100)..done];
            let reward =
                window.iter().map(|r| r.total_reward as f64).sum::<f64>() / window.len() as f64;
            let eval = run
                .evaluations
                .iter()
                .rfind(|e| e.actions == "sampled" && e.wall_clock_s <= t)
                .map_or("-".to_string(), |e| {
                    format!("{:.0}% ({})", 100.0 * e.win_rate, e.games)
                });
            writeln!(
                md,
                "| {} | {} | {} | {:.1} M | {reward:.2} | {eval} |",
                hours(t),
                run.name,
                last.episode,
                last.total_frames as f64 / 1e6,
            )?;
        }
    }
    writeln!(md)?;
    Ok(())
}

fn hours(seconds: f64) -> String {
    let minutes = (seconds / 60.0).round() as u64;
    format!("{} h {:02} min", minutes / 60, minutes % 60)
}

/// Writes the report of the runs at `target`; returns the report folder.
pub fn write_report(target: &str, options: &ReportOptions) -> Result<PathBuf> {
    let (root, runs) = find_runs(target)?;
    let out = root.join("report");
    std::fs::create_dir_all(&out).with_context(|| format!("could not create {}", out.display()))?;
    // Weight images of an earlier report may be of other units.
    for entry in std::fs::read_dir(&out)?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if (name.starts_with("weights_") || name.starts_with("change_")) && name.ends_with(".png") {
            std::fs::remove_file(entry.path())?;
        }
    }
    register_font()?;

    // Table I.
    let mut md = String::new();
    writeln!(md, "# Report: {}\n", root.display())?;
    writeln!(
        md,
        "Regenerated from the runs in `{}` by `pixel-perfect report`. Statistics are over all \
         episodes run; variance and standard deviation are the sample ones (dividing by n - 1), \
         SEM = std / sqrt(n), as in the paper. The paper's values are over 20,000 episodes.\n",
        root.display()
    )?;
    writeln!(md, "## Table I\n")?;
    writeln!(md, "| agent | metric | episodes | mean | variance | std | SEM | paper: mean | variance | std | SEM |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|")?;
    let mut table = Vec::new();
    for metric in ["loss", "total reward"] {
        for run in &runs {
            let values: Vec<f64> = run
                .metrics
                .iter()
                .map(|r| {
                    if metric == "loss" {
                        r.loss as f64
                    } else {
                        r.total_reward as f64
                    }
                })
                .collect();
            let s = summarize(&values);
            let paper = PAPER_TABLE_I
                .iter()
                .find(|(a, _, _)| *a == run.name)
                .map(|(_, loss, reward)| if metric == "loss" { *loss } else { *reward });
            let paper = paper.map_or("| - | - | - | -".to_string(), |p| {
                format!("| {:.2} | {:.2} | {:.2} | {:.2}", p[0], p[1], p[2], p[3])
            });
            writeln!(
                md,
                "| {} | {metric} | {} | {:.2} | {:.2} | {:.2} | {:.2} {paper} |",
                run.name, s.n, s.mean, s.variance, s.std, s.sem
            )?;
            table.push((run.name.clone(), metric, s));
        }
    }
    std::fs::write(
        out.join("table1.json"),
        serde_json::to_string_pretty(&table)?,
    )?;

    // Figures 2, 4, 5: the smoothed curves, against episodes as in the paper, and against
    // wall-clock time and emulator frames, the axes on which configurations compare fairly.
    let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
    let curve = |x: fn(&EpisodeRecord) -> f64,
                 y: fn(&EpisodeRecord) -> f64|
     -> Vec<(String, Vec<(f64, f64)>)> {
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
    };
    let agents = names.join(", ");
    let reward = |m: &EpisodeRecord| m.total_reward as f64;
    let reward_title = format!("Total reward per episode, smoothed over 100 episodes ({agents})");
    const REWARD_AXIS: &str = "total reward (agent points - computer points)";
    plot(
        &out.join("total_reward"),
        &reward_title,
        ("episode", REWARD_AXIS),
        &curve(|m| m.episode as f64, reward),
    )?;
    plot(
        &out.join("total_reward_by_time"),
        &reward_title,
        ("training time (minutes)", REWARD_AXIS),
        &curve(|m| m.wall_clock_s / 60.0, reward),
    )?;
    plot(
        &out.join("total_reward_by_frames"),
        &reward_title,
        ("emulator frames (millions)", REWARD_AXIS),
        &curve(|m| m.total_frames as f64 / 1e6, reward),
    )?;
    plot(
        &out.join("loss"),
        &format!("Loss per episode, smoothed over 100 episodes ({agents})"),
        ("episode", "loss"),
        &curve(|m| m.episode as f64, |m| m.loss as f64),
    )?;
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
    if runs.iter().any(|r| !r.evaluations.is_empty()) {
        let series = |x: fn(&EvaluationRecord) -> f64| -> Vec<(String, Vec<(f64, f64)>)> {
            let mut series = Vec::new();
            for run in &runs {
                for actions in ["sampled", "greedy"] {
                    let points: Vec<(f64, f64)> = run
                        .evaluations
                        .iter()
                        .filter(|e| e.actions == actions)
                        .map(|e| (x(e), 100.0 * e.win_rate))
                        .collect();
                    if !points.is_empty() {
                        series.push((format!("{} ({actions})", run.name), points));
                    }
                }
            }
            series
        };
        let title = format!("Win rate of the evaluations during training ({agents})");
        plot(
            &out.join("win_rate_by_time"),
            &title,
            ("training time (minutes)", "games won (%)"),
            &series(|e| e.wall_clock_s / 60.0),
        )?;
        plot(
            &out.join("win_rate_by_frames"),
            &title,
            ("emulator frames (millions)", "games won (%)"),
            &series(|e| e.total_frames as f64 / 1e6),
        )?;
        writeln!(md, "## Win rate during training\n")?;
        writeln!(
            md,
            "The evaluations made while training (`eval_every`), each of a few whole games with \
             actions sampled from the policy (as the paper evaluates) and with the most likely \
             action (greedy).\n"
        )?;
        writeln!(
            md,
            "![win rate against training time](win_rate_by_time.png) ([SVG](win_rate_by_time.svg))\n"
        )?;
        writeln!(
            md,
            "![win rate against emulator frames](win_rate_by_frames.png) ([SVG](win_rate_by_frames.svg))\n"
        )?;
    }
    write_progress_table(&mut md, &runs)?;

    // Figure 3 and the win rates need the models.
    writeln!(md, "## First-layer weights (Figure 3)\n")?;
    writeln!(
        md,
        "Each image is one hidden unit's 6,400 input weights as 80 x 80 pixels, scaled up {SCALE} \
         times: white positive, black negative, mid-gray zero, scaled by the 99th percentile of \
         the unit's absolute weights (the 1% beyond saturate). Shown per agent are the two units whose learned change has the most \
         spatial structure (correlation of neighbouring weights; noise scores 0): each unit's \
         weights, then the change training made to them (the weights minus their initial \
         values, drawn the same way); then a grid of all units' weights.\n"
    )?;
    let mut win_rows = Vec::new();
    for run in &runs {
        let policy = match Policy::<Compute>::load(&run.dir, &backend::device()) {
            Ok(p) => p.snapshot(),
            Err(e) => {
                writeln!(md, "{}: no model to draw or evaluate ({e}).\n", run.name)?;
                continue;
            }
        };
        if policy.input_size() == SIDE * SIDE {
            // What training changed: the weights minus their initial values, which the run's
            // seed gives back. Early in training the raw weights are mostly that initial noise.
            let initial = TrainingConfig::read(&run.dir.join(CONFIG_FILE))
                .ok()
                .map(|c| {
                    PolicyConfig::new()
                        .with_hidden_size(policy.hidden_size())
                        .with_num_actions(policy.num_actions())
                        .init::<Compute>(c.seed, &backend::device())
                        .snapshot()
                });
            let change = |j: usize| -> Option<Vec<f32>> {
                let initial = initial.as_ref()?.input_weights(j);
                Some(
                    policy
                        .input_weights(j)
                        .iter()
                        .zip(initial)
                        .map(|(w, w0)| w - w0)
                        .collect(),
                )
            };
            let mut ranked: Vec<(usize, f64)> = (0..policy.hidden_size())
                .map(|j| {
                    (
                        j,
                        structure(&change(j).unwrap_or_else(|| policy.input_weights(j)), SIDE),
                    )
                })
                .collect();
            ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
            let mut line = format!("**{}**:", run.name);
            for &(j, score) in ranked.iter().take(2) {
                let file = format!("weights_{}_neuron{j}.png", run.name);
                weight_image(&policy.input_weights(j), SCALE).save(out.join(&file))?;
                write!(line, " ![unit {j}]({file})")?;
                if let Some(delta) = change(j) {
                    let file = format!("change_{}_neuron{j}.png", run.name);
                    weight_image(&delta, SCALE).save(out.join(&file))?;
                    write!(line, " ![change of unit {j}]({file})")?;
                }
                write!(line, " (unit {j}, structure {score:.2})")?;
            }
            let grid = format!("weights_{}_all.png", run.name);
            weight_grid(&policy, 20).save(out.join(&grid))?;
            writeln!(
                md,
                "{line}\n\nAll {} units: [{grid}]({grid})\n",
                policy.hidden_size()
            )?;
        }
        let e = win_rate(run, &policy, options)?;
        win_rows.push((run, e));
    }

    writeln!(md, "## Win rate, training time, episodes, frames\n")?;
    writeln!(
        md,
        "Win rate over whole games with actions sampled from the policy, as the paper evaluated, \
         with its 95% Wilson interval.\n"
    )?;
    writeln!(md, "| agent | games | win rate (95% CI) | points for / against | training time | episodes | emulator frames | paper: time | win rate | frames |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|")?;
    for (run, e) in &win_rows {
        let last = run.metrics.last().expect("non-empty");
        let paper = PAPER_AGENTS
            .iter()
            .find(|(a, ..)| *a == run.name)
            .map_or("| - | - | -".to_string(), |(_, t, w, f)| {
                format!("| {t} | {w} | {f}")
            });
        writeln!(
            md,
            "| {} | {} | {:.1}% ({:.1}-{:.1}%) | {:.2} / {:.2} | {} | {} | {} {paper} |",
            run.name,
            e.games,
            100.0 * e.win_rate,
            100.0 * e.win_rate_low,
            100.0 * e.win_rate_high,
            e.mean_points_for,
            e.mean_points_against,
            hours(last.wall_clock_s),
            last.episode,
            last.total_frames,
        )?;
    }
    let path = out.join("report.md");
    std::fs::write(&path, md).with_context(|| format!("could not write {}", path.display()))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_by_hand() {
        // 2, 4, 4, 4, 5, 5, 7, 9: mean 5, squared deviations sum to 32, sample variance 32/7.
        let s = summarize(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]);
        assert_eq!(s.n, 8);
        assert!((s.mean - 5.0).abs() < 1e-12);
        assert!((s.variance - 32.0 / 7.0).abs() < 1e-12);
        assert!((s.std - (32.0f64 / 7.0).sqrt()).abs() < 1e-12);
        assert!((s.sem - (32.0f64 / 7.0).sqrt() / 8f64.sqrt()).abs() < 1e-12);
        assert_eq!(summarize(&[3.0]).variance, 0.0);
    }

    #[test]
    fn smoothing_is_a_trailing_mean() {
        assert_eq!(smooth(&[1.0, 3.0, 5.0, 7.0], 2), vec![1.0, 2.0, 4.0, 6.0]);
        assert_eq!(smooth(&[1.0, 3.0, 5.0], 100), vec![1.0, 2.0, 3.0]);
    }

    #[test]
    fn structure_tells_shapes_from_noise() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let noise: Vec<f32> = (0..6400).map(|_| rng.random_range(-1.0..1.0)).collect();
        // A bright vertical band, like a paddle's column.
        let band: Vec<f32> = (0..6400)
            .map(|i| {
                if (30..40).contains(&(i % 80)) {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        assert!(structure(&noise, 80).abs() < 0.05);
        assert!(structure(&band, 80) > 0.8);
    }

    #[test]
    fn weight_images_are_white_positive_black_negative() {
        let mut w = vec![0.0f32; 6400];
        w[0] = 2.0;
        w[1] = -2.0;
        let img = weight_image(&w, 4);
        assert_eq!(img.dimensions(), (320, 320));
        assert_eq!(img.get_pixel(0, 0).0, [255]);
        assert_eq!(img.get_pixel(4, 0).0, [0]);
        assert_eq!(img.get_pixel(319, 319).0, [128]);
    }
}
