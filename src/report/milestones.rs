//! How fast each agent got there: the training time (and frames) at which its training games
//! first reached 95% wins and a mean score of +20 over the trailing 100, and the win rate and
//! score of its snapshots (`snapshot_every_minutes`) evaluated at the same training times for
//! every seed, across seeds as rliable makes it. Saved as `milestones.json`.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use serde::Serialize;

use super::runs::{AgentRun, SweepAgent};
use super::sweep::{across_seeds, across_seeds_cells, AcrossSeeds};
use super::win_rates::{evaluate_saved, score_with_interval, win_rate_with_interval};
use super::ReportOptions;
use crate::eval::SavedPolicy;
use crate::files::write_atomically;
use crate::metrics::EpisodeRecord;
use crate::run_dir::RunDir;
use crate::snapshots;

/// The file of these numbers in the report folder.
const MILESTONES_FILE: &str = "milestones.json";
/// Training games in the trailing window of the targets.
pub(super) const WINDOW: usize = 100;
/// The targets: a win rate and a mean score (points for minus against) over the window.
const WIN_TARGET: f64 = 0.95;
const SCORE_TARGET: f64 = 20.0;

/// Where a run first reached a target over its trailing window of training games.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub(super) struct Reached {
    pub episode: u64,
    pub minutes: f64,
    pub total_frames: u64,
}

/// A run's way to one target: when it got there, or the best it reached and when.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub(super) struct Target {
    pub reached: Option<Reached>,
    /// The best value of the trailing window over the run, and where it was.
    pub best: f64,
    pub best_at: Option<Reached>,
}

/// The trailing-window win rate and mean score after each episode from the `WINDOW`th on.
fn trailing(metrics: &[EpisodeRecord]) -> Vec<(&EpisodeRecord, f64, f64)> {
    let score = |e: &EpisodeRecord| e.agent_points as f64 - e.computer_points as f64;
    let won = |e: &EpisodeRecord| (e.agent_points > e.computer_points) as u32 as f64;
    let (mut wins, mut scores) = (0.0, 0.0);
    let mut out = Vec::new();
    for (i, e) in metrics.iter().enumerate() {
        wins += won(e);
        scores += score(e);
        if i >= WINDOW {
            wins -= won(&metrics[i - WINDOW]);
            scores -= score(&metrics[i - WINDOW]);
        }
        if i + 1 >= WINDOW {
            out.push((e, wins / WINDOW as f64, scores / WINDOW as f64));
        }
    }
    out
}

fn at(e: &EpisodeRecord) -> Reached {
    Reached {
        episode: e.episode,
        minutes: e.wall_clock_s / 60.0,
        total_frames: e.total_frames,
    }
}

/// The run's way to `target` of the trailing value that `pick` takes (win rate or score).
fn target(metrics: &[EpisodeRecord], target: f64, pick: impl Fn(f64, f64) -> f64) -> Target {
    let mut way = Target {
        reached: None,
        best: f64::NEG_INFINITY,
        best_at: None,
    };
    for (e, wins, score) in trailing(metrics) {
        let value = pick(wins, score);
        if value > way.best {
            way.best = value;
            way.best_at = Some(at(e));
        }
        if value >= target && way.reached.is_none() {
            way.reached = Some(at(e));
        }
    }
    way
}

#[derive(Serialize)]
struct SeedTargets {
    seed: Option<u64>,
    run: String,
    wins_95: Target,
    score_20: Target,
}

/// One snapshot mark of one seed, evaluated.
#[derive(Serialize)]
struct SeedAtMark {
    seed: Option<u64>,
    run: String,
    episodes: u64,
    total_frames: u64,
    elapsed_s: f64,
    games: u64,
    win_rate: f64,
    score: f64,
    score_low: f64,
    score_high: f64,
}

#[derive(Serialize)]
struct AtMark {
    agent: String,
    minute: f64,
    seeds: Vec<SeedAtMark>,
    win_rate: AcrossSeeds,
    score: AcrossSeeds,
}

#[derive(Serialize)]
struct Milestones {
    window: usize,
    win_target: f64,
    score_target: f64,
    targets: Vec<SeedTargets>,
    at_training_times: Vec<AtMark>,
}

/// The agents' runs, as (agent, seed, run): a sweep's seeds, or runs of one seed each.
pub(super) type Runs<'a> = Vec<(&'a str, Option<u64>, &'a AgentRun)>;

/// A sweep's runs in that form.
pub(super) fn sweep_runs(agents: &[SweepAgent]) -> Runs<'_> {
    agents
        .iter()
        .flat_map(|a| a.seeds.iter().map(|(s, r)| (a.name.as_str(), Some(*s), r)))
        .collect()
}

/// Both sections into `md`, and `milestones.json` into `out`.
pub(super) fn write_milestones(
    md: &mut String,
    runs: &Runs,
    out: &Path,
    options: &ReportOptions,
) -> Result<()> {
    let targets = write_targets(md, runs)?;
    let at_training_times = write_at_training_times(md, runs, options)?;
    let milestones = Milestones {
        window: WINDOW,
        win_target: WIN_TARGET,
        score_target: SCORE_TARGET,
        targets,
        at_training_times,
    };
    let path = out.join(MILESTONES_FILE);
    write_atomically(&path, serde_json::to_string_pretty(&milestones)?.as_bytes())
}

fn describe(way: &Target, unit: impl Fn(f64) -> String) -> String {
    match (way.reached, way.best_at) {
        (Some(r), _) => format!(
            "{:.1} min, {:.1} M frames (episode {})",
            r.minutes,
            r.total_frames as f64 / 1e6,
            r.episode
        ),
        (None, Some(b)) => format!(
            "not reached; best {} at {:.1} min",
            unit(way.best),
            b.minutes
        ),
        (None, None) => format!("fewer than {WINDOW} games"),
    }
}

fn write_targets(md: &mut String, runs: &Runs) -> Result<Vec<SeedTargets>> {
    writeln!(md, "## Time to 95% wins and to a score of +20\n")?;
    writeln!(
        md,
        "The training time and emulator frames at which the trailing {WINDOW} training games \
         (actions sampled, as they were played) first won {:.0}% or more, and first scored a \
         mean of {SCORE_TARGET:+} or more (points for minus against); where a run never did, \
         the best it reached and when.\n",
        100.0 * WIN_TARGET
    )?;
    writeln!(md, "| agent | seed | 95% wins | score +20 |")?;
    writeln!(md, "|---|---|---|---|")?;
    let mut rows = Vec::new();
    for (agent, seed, run) in runs {
        let wins_95 = target(&run.metrics, WIN_TARGET, |w, _| w);
        let score_20 = target(&run.metrics, SCORE_TARGET, |_, s| s);
        writeln!(
            md,
            "| {agent} | {} | {} | {} |",
            seed.map_or("-".into(), |s| s.to_string()),
            describe(&wins_95, |w| format!("{:.0}%", 100.0 * w)),
            describe(&score_20, |s| format!("{s:+.2}")),
        )?;
        rows.push(SeedTargets {
            seed: *seed,
            run: run.name.clone(),
            wins_95,
            score_20,
        });
    }
    writeln!(md)?;
    Ok(rows)
}

/// The snapshot marks of each agent, each seed's snapshot at each evaluated over the report's
/// games, and the statistics across the seeds that have it.
fn write_at_training_times(
    md: &mut String,
    runs: &Runs,
    options: &ReportOptions,
) -> Result<Vec<AtMark>> {
    let mut grouped: Vec<(&str, f64, Vec<SeedAtMark>)> = Vec::new();
    let mut rows = String::new();
    for (agent, seed, run) in runs {
        for snapshot in snapshots::find(&RunDir::new(&run.dir).snapshots())? {
            let minute = snapshot.info.minute;
            let name = format!("{} at {minute} min", run.name);
            let policy = SavedPolicy::load(&snapshot.dir)?;
            let saved = evaluate_saved(&name, &snapshot.dir, &policy, &options.rules, options)?;
            let e = &saved.evaluation;
            writeln!(
                rows,
                "| {agent} | {minute} | {} | {:.2} | {} | {} | {} | {} |",
                seed.map_or("-".into(), |s| s.to_string()),
                snapshot.info.elapsed_s / 60.0,
                snapshot.info.episodes,
                snapshot.info.total_frames,
                win_rate_with_interval(e),
                score_with_interval(e),
            )?;
            let entry = SeedAtMark {
                seed: *seed,
                run: run.name.clone(),
                episodes: snapshot.info.episodes,
                total_frames: snapshot.info.total_frames,
                elapsed_s: snapshot.info.elapsed_s,
                games: e.games,
                win_rate: e.win_rate,
                score: e.mean_score,
                score_low: e.mean_score_low,
                score_high: e.mean_score_high,
            };
            match grouped
                .iter_mut()
                .find(|(a, m, _)| a == agent && *m == minute)
            {
                Some((.., seeds)) => seeds.push(entry),
                None => grouped.push((agent, minute, vec![entry])),
            }
        }
    }
    if grouped.is_empty() {
        return Ok(Vec::new());
    }
    let marks = across_seeds_at_marks(grouped);
    write_marks_table(md, &marks, &rows, options.games)?;
    Ok(marks)
}

/// Each agent's mark with its seeds' figures and the statistics across them, by agent and
/// minute.
fn across_seeds_at_marks(grouped: Vec<(&str, f64, Vec<SeedAtMark>)>) -> Vec<AtMark> {
    let mut marks: Vec<AtMark> = grouped
        .into_iter()
        .map(|(agent, minute, seeds)| {
            let wins: Vec<f64> = seeds.iter().map(|s| s.win_rate).collect();
            let scores: Vec<f64> = seeds.iter().map(|s| s.score).collect();
            AtMark {
                agent: agent.to_string(),
                minute,
                win_rate: across_seeds(&wins),
                score: across_seeds(&scores),
                seeds,
            }
        })
        .collect();
    marks.sort_by(|a, b| a.agent.cmp(&b.agent).then(a.minute.total_cmp(&b.minute)));
    marks
}

/// The section's tables: across seeds at each mark, then per seed (`rows`, already written).
fn write_marks_table(md: &mut String, marks: &[AtMark], rows: &str, games: u64) -> Result<()> {
    writeln!(md, "## Win rate and score at the same training times\n")?;
    writeln!(
        md,
        "The policy as it was at each mark of training time (`snapshot_every_minutes`: its \
         copy at the first update past the mark), over {} whole games with actions sampled; \
         across seeds the mean and IQM with their 95% bootstrap intervals, as in the final \
         table.\n",
        games
    )?;
    writeln!(md, "| agent | minutes | seeds | win rate: mean (95% CI) | IQM (95% CI) | score: mean (95% CI) | IQM (95% CI) |")?;
    writeln!(md, "|---|---|---|---|---|---|---|")?;
    for m in marks {
        writeln!(
            md,
            "| {} | {} | {} | {} |",
            m.agent,
            m.minute,
            m.seeds.len(),
            across_seeds_cells(&m.win_rate, &m.score),
        )?;
    }
    writeln!(md, "\nPer seed:\n")?;
    writeln!(md, "| agent | minutes | seed | taken at (min) | episodes | emulator frames | win rate (95% CI) | score (95% CI) |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|")?;
    md.push_str(rows);
    writeln!(md)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn game(episode: u64, points_for: u32, points_against: u32) -> EpisodeRecord {
        EpisodeRecord {
            episode,
            steps: 1000,
            episode_frames: 4000,
            total_frames: episode * 4000,
            total_reward: points_for as f32 - points_against as f32,
            mean_reward_per_step: 0.0,
            loss: 0.0,
            agent_points: points_for,
            computer_points: points_against,
            wall_clock_s: episode as f64 * 6.0,
        }
    }

    #[test]
    fn the_targets_are_first_reached_over_a_full_window_of_training_games() {
        // 100 lost games 0-21, then 100 won 21-0: with k won games in the window, the win rate
        // is k / 100 (95% at k = 95, episode 195) and the score 21 (2k - 100) / 100 (+20 from
        // k = 98, episode 198).
        let games: Vec<EpisodeRecord> = (1..=200)
            .map(|i| {
                if i <= 100 {
                    game(i, 0, 21)
                } else {
                    game(i, 21, 0)
                }
            })
            .collect();
        let wins = target(&games, WIN_TARGET, |w, _| w);
        assert_eq!(wins.reached.unwrap().episode, 195);
        assert_eq!(wins.reached.unwrap().minutes, 195.0 * 6.0 / 60.0);
        assert_eq!(wins.reached.unwrap().total_frames, 195 * 4000);
        let score = target(&games, SCORE_TARGET, |_, s| s);
        assert_eq!(score.reached.unwrap().episode, 198);
        assert_eq!(score.best, 21.0);
    }

    #[test]
    fn a_target_not_reached_gives_the_best_window_and_where() {
        // Alternating 21-19 wins and 15-21 losses, then a stretch of wins 21-10.
        let mut games: Vec<EpisodeRecord> = (1..=150)
            .map(|i| {
                if i % 2 == 0 {
                    game(i, 21, 19)
                } else {
                    game(i, 15, 21)
                }
            })
            .collect();
        games.extend((151..=200).map(|i| game(i, 21, 10)));
        let score = target(&games, SCORE_TARGET, |_, s| s);
        assert!(score.reached.is_none());
        // The last window: 25 games of +2, 25 of -6 and 50 of +11: +4.5.
        assert_eq!(score.best_at.unwrap().episode, 200);
        assert!((score.best - 4.5).abs() < 1e-9);
        let wins = target(&games, WIN_TARGET, |w, _| w);
        assert!(wins.reached.is_none());
        assert!((wins.best - 0.75).abs() < 1e-9);
        // Fewer games than the window: nothing to say.
        let short = target(&games[..99], WIN_TARGET, |w, _| w);
        assert_eq!((short.reached, short.best_at), (None, None));
    }
}
