//! The parts of `report.md` that belong to no figure or table of the paper: its title and
//! introduction, the table of every run's progress against training time, and the file itself.

use crate::files::write_atomically;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;

use super::runs::AgentRun;
use pong_env::RulesOverride;

/// The report's file in the report folder.
pub(super) const REPORT_FILE: &str = "report.md";

/// The title of the report of the runs in `root`, how its statistics are made and the rules
/// its games are played under.
pub(super) fn write_header(md: &mut String, root: &Path, rules: &RulesOverride) -> Result<()> {
    writeln!(md, "# Report: {}\n", root.display())?;
    writeln!(
        md,
        "Regenerated from the runs in `{}` by `pixel-perfect report`. Statistics are over all \
         episodes run; variance and standard deviation are the sample ones (dividing by n - 1), \
         SEM = std / sqrt(n), as in the paper. The paper's values are over 20,000 episodes.\n",
        root.display()
    )?;
    if rules.is_empty() {
        writeln!(
            md,
            "Every game is played under its run's own rules (frameskip and sticky actions, from \
             its `config.json`).\n"
        )?;
    } else {
        writeln!(
            md,
            "The win rates and scores of the models and snapshots are played under {} in place \
             of each run's own rules; the training curves, and the evaluations made during \
             training, are under the runs' own.\n",
            rules.describe()
        )?;
    }
    Ok(())
}

/// Writes `md` as the report in `out`.
pub(super) fn save(md: &str, out: &Path) -> Result<()> {
    let path = out.join(REPORT_FILE);
    write_atomically(&path, md.as_bytes())
}

/// `seconds` as hours and minutes, such as `1 h 05 min`.
pub(super) fn hours(seconds: f64) -> String {
    let minutes = (seconds / 60.0).round() as u64;
    format!("{} h {:02} min", minutes / 60, minutes % 60)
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
/// reward of the last 100 episodes before then, and the latest evaluation before then (win
/// rate and score).
pub(super) fn write_progress_table(md: &mut String, runs: &[AgentRun]) -> Result<()> {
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
         far, the mean total reward of the last 100 episodes, and the win rate (games in \
         brackets) and mean score of the latest evaluation during training (sampled \
         actions).\n"
    )?;
    writeln!(
        md,
        "| time | agent | episodes | frames | total reward (last 100) | win rate (latest eval) | score (latest eval) |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|")?;
    for &m in &minutes {
        for run in runs {
            write_progress_row(md, run, m * 60.0)?;
        }
    }
    writeln!(md)?;
    Ok(())
}

/// The progress table's row of `run` after `t` seconds of training.
fn write_progress_row(md: &mut String, run: &AgentRun, t: f64) -> Result<()> {
    let done = run.metrics.partition_point(|r| r.wall_clock_s <= t);
    let stopped = done == run.metrics.len() && run.metrics[done - 1].wall_clock_s < t - 60.0;
    if done == 0 || stopped {
        // Not started yet, or stopped more than a minute before this time.
        writeln!(md, "| {} | {} | - | - | - | - | - |", hours(t), run.name)?;
        return Ok(());
    }
    let last = &run.metrics[done - 1];
    let window = &run.metrics[done.saturating_sub(100)..done];
    let reward = window.iter().map(|r| r.total_reward as f64).sum::<f64>() / window.len() as f64;
    let eval = run
        .evaluations
        .iter()
        .rfind(|e| e.actions == "sampled" && e.wall_clock_s <= t)
        .map_or("- | -".to_string(), |e| {
            format!(
                "{:.0}% ({}) | {:+.2}",
                100.0 * e.win_rate,
                e.games,
                e.mean_score
            )
        });
    writeln!(
        md,
        "| {} | {} | {} | {:.1} M | {reward:.2} | {eval} |",
        hours(t),
        run.name,
        last.episode,
        last.total_frames as f64 / 1e6,
    )?;
    Ok(())
}
