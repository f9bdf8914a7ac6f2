//! The paper's win measure, most likely: the share of training episodes the agent won (more
//! points than the computer within the episode), over the last 100 and the last 1,000
//! episodes and over the whole run, each with its 95% Wilson interval. It is read from
//! `metrics.csv` and plays no game; the whole-game evaluation is [`super::win_rates`].

use std::fmt::Write as _;

use anyhow::Result;
use serde::Serialize;

use super::runs::AgentRun;
use crate::eval::wilson_interval;
use crate::metrics::EpisodeRecord;

/// The file of the training-episode win rates in the report folder.
pub const FILE: &str = "episode_wins.json";

/// The windows counted: the last N episodes, or the whole run.
pub const WINDOWS: [(&str, Option<usize>); 3] = [
    ("last 100", Some(100)),
    ("last 1,000", Some(1000)),
    ("whole run", None),
];

/// What the report says of the two measures, and which one the paper most likely used.
pub const EXPLANATION: &str = "Two win rates, measured differently. **Whole games**: the final \
model plays whole games (to 21 points) with actions sampled from the policy, as `eval` does. \
**Training episodes**: the share of the episodes training played in which the agent scored \
more points than the computer within the episode (its points and the computer's are in \
`metrics.csv`); an episode cut at `max_steps` counts by the points scored before the cut, so \
for an agent cut at 1,000 steps (agent 1) an episode is a fraction of a game and a lead in it \
is not a won game. The paper gives win rates (28% for agent 1, 95% for agents 2 and 3) \
without saying how it counted; the only episodes it describes are its training episodes, cut \
as above, so its figures are most likely training-episode counts: compare them with the \
training-episode columns, not with the whole games.";

/// The training episodes won in one window of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeWins {
    pub window: &'static str,
    pub episodes: u64,
    /// Episodes with more points for the agent than for the computer.
    pub wins: u64,
    /// Episodes with as many points for each.
    pub draws: u64,
    pub win_rate: f64,
    /// The win rate's 95% Wilson interval.
    pub win_rate_low: f64,
    pub win_rate_high: f64,
}

/// The training episodes won over each of [`WINDOWS`] of `metrics` (a run's rows, in order).
/// A window longer than the run counts the whole run.
pub fn episode_wins(metrics: &[EpisodeRecord]) -> Vec<EpisodeWins> {
    WINDOWS
        .iter()
        .map(|&(window, last)| {
            let n = last.map_or(metrics.len(), |last| last.min(metrics.len()));
            let rows = &metrics[metrics.len() - n..];
            let wins = rows
                .iter()
                .filter(|r| r.agent_points > r.computer_points)
                .count() as u64;
            let draws = rows
                .iter()
                .filter(|r| r.agent_points == r.computer_points)
                .count() as u64;
            let episodes = n as u64;
            let (low, high) = wilson_interval(wins, episodes);
            EpisodeWins {
                window,
                episodes,
                wins,
                draws,
                win_rate: if episodes == 0 {
                    0.0
                } else {
                    wins as f64 / episodes as f64
                },
                win_rate_low: low,
                win_rate_high: high,
            }
        })
        .collect()
}

/// A win rate with its interval, such as `22.1% (19.6-24.8%)`.
pub fn with_interval(w: &EpisodeWins) -> String {
    format!(
        "{:.1}% ({:.1}-{:.1}%)",
        100.0 * w.win_rate,
        100.0 * w.win_rate_low,
        100.0 * w.win_rate_high
    )
}

/// A run's training-episode win rates, by run.
#[derive(Debug, Serialize)]
pub struct RunEpisodeWins {
    pub agent: String,
    pub windows: Vec<EpisodeWins>,
}

/// The section of a report of single runs: a row per run, a column per window, beside the
/// paper's win rate; returns what [`FILE`] holds.
pub fn write_runs(
    md: &mut String,
    runs: &[AgentRun],
    paper: impl Fn(&str) -> Option<&'static str>,
) -> Result<Vec<RunEpisodeWins>> {
    writeln!(md, "## Win rate in the training episodes\n")?;
    writeln!(md, "{EXPLANATION}\n")?;
    write_header(md, "agent")?;
    let mut all = Vec::new();
    for run in runs {
        let windows = episode_wins(&run.metrics);
        write_row(md, &run.name, &windows, paper(&run.name))?;
        all.push(RunEpisodeWins {
            agent: run.name.clone(),
            windows,
        });
    }
    writeln!(md)?;
    Ok(all)
}

/// The table's header, its first column named `first`.
pub fn write_header(md: &mut String, first: &str) -> Result<()> {
    let windows: Vec<String> = WINDOWS
        .iter()
        .map(|(w, _)| format!("won, {w} (95% CI)"))
        .collect();
    writeln!(
        md,
        "| {first} | {} | drawn, last 1,000 | paper: win rate |",
        windows.join(" | ")
    )?;
    writeln!(md, "|---|{}---|---|", "---|".repeat(WINDOWS.len()))?;
    Ok(())
}

/// A row of the table.
pub fn write_row(
    md: &mut String,
    name: &str,
    windows: &[EpisodeWins],
    paper: Option<&str>,
) -> Result<()> {
    let cells: Vec<String> = windows
        .iter()
        .map(|w| format!("{} of {}: {}", w.wins, w.episodes, with_interval(w)))
        .collect();
    let drawn = &windows[1];
    writeln!(
        md,
        "| {name} | {} | {:.1}% | {} |",
        cells.join(" | "),
        100.0 * drawn.draws as f64 / drawn.episodes.max(1) as f64,
        paper.unwrap_or("-")
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(agent_points: u32, computer_points: u32) -> EpisodeRecord {
        EpisodeRecord {
            agent_points,
            computer_points,
            ..EpisodeRecord::default()
        }
    }

    #[test]
    fn wins_are_counted_over_each_window_by_hand() {
        // 1,200 episodes: the first 200 all won, then a win every fourth episode, and a draw
        // every fourth (offset by one).
        let mut rows: Vec<EpisodeRecord> = (0..200).map(|_| episode(5, 3)).collect();
        rows.extend((0..1000).map(|i| match i % 4 {
            0 => episode(4, 2),
            1 => episode(2, 2),
            _ => episode(1, 6),
        }));
        let w = episode_wins(&rows);
        assert_eq!(w.len(), 3);
        // The last 100: episodes 1,100..1,200, i = 900..1000, 25 wins and 25 draws.
        assert_eq!((w[0].episodes, w[0].wins, w[0].draws), (100, 25, 25));
        assert_eq!((w[1].episodes, w[1].wins, w[1].draws), (1000, 250, 250));
        assert_eq!((w[2].episodes, w[2].wins, w[2].draws), (1200, 450, 250));
        assert!((w[2].win_rate - 0.375).abs() < 1e-12);
        let (low, high) = wilson_interval(25, 100);
        assert_eq!((w[0].win_rate_low, w[0].win_rate_high), (low, high));
        assert!(low < 0.25 && 0.25 < high);
    }

    #[test]
    fn a_run_shorter_than_a_window_counts_all_it_has() {
        let rows = vec![episode(3, 1), episode(0, 2), episode(1, 1)];
        let w = episode_wins(&rows);
        for window in &w {
            assert_eq!((window.episodes, window.wins, window.draws), (3, 1, 1));
        }
        assert!(episode_wins(&[])
            .iter()
            .all(|w| w.episodes == 0 && w.win_rate == 0.0));
    }
}
