//! `status DIR`: a line per run of a sweep (or of any folder of runs): episodes, frames,
//! recent reward, and whether it is done, running, stopped or failed; with the Slurm state
//! of its task where the sweep was submitted and `squeue` is here.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use pixel_perfect::config::TrainingConfig;
use pixel_perfect::run_dir::{RunLength, CONFIG_FILE, METRICS_FILE};
use pixel_perfect::sweep::{run_progress, slurm_states, RunProgress, RunState, Sweep};

#[derive(clap::Args)]
pub struct Args {
    /// A sweep's directory (or any folder of runs, or one run directory).
    dir: PathBuf,
}

/// One line of the table.
struct Line {
    run: String,
    seed: String,
    progress: Result<RunProgress>,
    slurm: Option<String>,
}

pub fn run(args: Args) -> Result<()> {
    let dir = &args.dir;
    if !dir.is_dir() {
        bail!(
            "{} is not a directory: give a sweep's directory (artifacts/sweeps/<experiment> by \
             default) or a folder of runs",
            dir.display()
        );
    }
    let mut lines = Vec::new();
    let mut notes = Vec::new();
    match Sweep::read(dir)? {
        Some(sweep) => {
            let states = slurm_states(&sweep);
            println!(
                "sweep {} ({}): {} agent(s) x {} seed(s) in {}",
                sweep.experiment,
                sweep.source,
                sweep.agents.len(),
                sweep.seeds.len(),
                dir.display()
            );
            if let Some(job) = sweep.slurm_jobs.last() {
                let ids: Vec<&str> = sweep.slurm_jobs.iter().map(|j| j.id.as_str()).collect();
                println!(
                    "Slurm job(s) {} (latest: array {})",
                    ids.join(", "),
                    job.array
                );
                if states.is_none() {
                    notes.push("squeue was not found here: the tasks' Slurm states are not shown");
                }
            }
            for (i, run) in sweep.runs.iter().enumerate() {
                lines.push(Line {
                    run: run.agent.clone(),
                    seed: run.seed.to_string(),
                    progress: run_progress(&sweep.run_dir(i), Some(run.length())),
                    slurm: states
                        .as_ref()
                        .map(|s| s.get(&i).cloned().unwrap_or_else(|| "-".into())),
                });
            }
        }
        None => {
            let runs = find_runs(dir);
            if runs.is_empty() {
                bail!(
                    "{} holds no sweep (sweep.json) and no runs (a folder with {CONFIG_FILE})",
                    dir.display()
                );
            }
            for run in runs {
                let name = run
                    .strip_prefix(dir)
                    .ok()
                    .filter(|p| !p.as_os_str().is_empty())
                    .map_or_else(|| run.display().to_string(), |p| p.display().to_string());
                let seed = TrainingConfig::read(&run.join(CONFIG_FILE))
                    .map_or("?".to_string(), |c| c.seed.to_string());
                lines.push(Line {
                    run: name,
                    seed,
                    progress: run_progress(&run, None),
                    slurm: None,
                });
            }
        }
    }
    print_table(&lines);
    for note in notes {
        println!("({note})");
    }
    Ok(())
}

/// Run directories at or under `dir` (three levels down at most), in order.
fn find_runs(dir: &Path) -> Vec<PathBuf> {
    fn walk(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) {
        if dir.join(CONFIG_FILE).is_file() || dir.join(METRICS_FILE).is_file() {
            out.push(dir.to_path_buf());
            return;
        }
        if depth == 0 {
            return;
        }
        let mut children: Vec<PathBuf> = std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        children.sort();
        for child in children {
            walk(&child, depth - 1, out);
        }
    }
    let mut out = Vec::new();
    walk(dir, 3, &mut out);
    out
}

fn print_table(lines: &[Line]) {
    let slurm = lines.iter().any(|l| l.slurm.is_some());
    let mut rows: Vec<[String; 7]> = vec![[
        "run".into(),
        "seed".into(),
        "episodes".into(),
        "frames".into(),
        "reward(100)".into(),
        "state".into(),
        if slurm { "slurm".into() } else { String::new() },
    ]];
    let mut details: Vec<Option<String>> = vec![None];
    for line in lines {
        let (episodes, frames, reward, state, detail) = match &line.progress {
            Ok(p) => (
                // The run's length is in frames where it has a frame limit.
                match p.length {
                    Some(RunLength {
                        max_frames: None,
                        episodes,
                    }) => format!("{}/{episodes}", p.episodes),
                    Some(_) => p.episodes.to_string(),
                    None => format!("{}/?", p.episodes),
                },
                match p.length.and_then(|l| l.max_frames) {
                    Some(max) => format!("{}/{}", thousands(p.frames), thousands(max)),
                    None => thousands(p.frames),
                },
                p.recent_reward
                    .map_or("-".to_string(), |r| format!("{r:+.2}")),
                p.state.to_string(),
                match &p.state {
                    RunState::Failed(error) => Some(error.clone()),
                    _ => None,
                },
            ),
            Err(e) => (
                "?".into(),
                "?".into(),
                "?".into(),
                "unreadable".into(),
                Some(format!("{e:#}")),
            ),
        };
        rows.push([
            line.run.clone(),
            line.seed.clone(),
            episodes,
            frames,
            reward,
            state,
            line.slurm.clone().unwrap_or_default(),
        ]);
        details.push(detail);
    }
    let widths: Vec<usize> = (0..7)
        .map(|c| rows.iter().map(|r| r[c].chars().count()).max().unwrap_or(0))
        .collect();
    for (row, detail) in rows.iter().zip(&details) {
        let mut text = String::new();
        for (c, cell) in row.iter().enumerate() {
            let right = (1..=4).contains(&c);
            let cell = if right {
                format!("{cell:>w$}", w = widths[c])
            } else {
                format!("{cell:<w$}", w = widths[c])
            };
            text.push_str(&cell);
            text.push_str("  ");
        }
        println!("{}", text.trim_end());
        if let Some(detail) = detail {
            for line in detail.lines() {
                println!("    {line}");
            }
        }
    }
}

/// 12345678 as 12,345,678.
fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}
