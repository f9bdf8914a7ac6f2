//! Sweeps: an experiment's agents times a list of seeds, each an ordinary run of `train` in
//! `DIR/<agent>/seed-<S>/`, resumable on its own.
//!
//! - [`Sweep`]: what a sweep is, expanded into its runs, each with the exact command that
//!   trains it; saved in the sweep's directory as `sweep.json` (the manifest).
//! - [`run_local`]: the local executor, each run a process of this program, a few at a time,
//!   with one display of the whole sweep; Ctrl-C and SIGTERM are passed on to every run.
//! - [`slurm_script`], [`submit`], [`slurm_states`]: the Slurm executor, a job array with a
//!   task per run.
//! - [`run_progress`]: where a run stands (episodes, frames, recent reward, done / running /
//!   stopped / failed), for `status` and for resuming only what is unfinished.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::config::Settings;
use crate::experiment::Experiment;
use crate::files::{write_atomically, RunLock};
use crate::run_dir::{RunDir, RunLength};

/// The manifest of a sweep, in its directory.
pub const MANIFEST_FILE: &str = "sweep.json";
/// The Slurm batch script of a sweep, in its directory.
pub const SCRIPT_FILE: &str = "sweep.sbatch";
/// Where Slurm writes its own messages about the tasks (`%A_%a.out`), in the sweep's directory.
pub const SLURM_OUTPUT_DIR: &str = "slurm";
/// Each run's output (the `train` process's stdout and stderr), in its run directory; every
/// attempt starts with a line beginning with [`ATTEMPT_MARK`].
pub const LOG_FILE: &str = "train.log";
pub const ATTEMPT_MARK: &str = "== ";
/// The most runs a sweep may have.
pub const MAX_RUNS: usize = 1000;
/// Seconds before the time limit that Slurm sends a task SIGTERM (`--signal`): time for the
/// update under way (a whole game of Pong takes some seconds) and the checkpoint.
pub const SIGNAL_LEAD_S: u64 = 120;
/// The shortest `--time` a Slurm sweep takes.
pub const MIN_TIME_S: u64 = 300;

/// What is wrong with a sweep's flags, or with its directory.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error(
        "--seeds {given}: {problem}; give seeds as a range (0-4), a list (0,3,7) or both (0-2,9)"
    )]
    Seeds { given: String, problem: String },
    #[error("--time {given}: {problem}; give it as HH:MM:SS (or D-HH:MM:SS), at least 00:05:00")]
    Time { given: String, problem: String },
    #[error("--partition {0:?}: a partition is letters, digits, '-', '_' and '.' (several: comma-separated)")]
    Partition(String),
    #[error("--jobs must be at least 1")]
    Jobs,
    #[error(
        "a sweep has at most {MAX_RUNS} runs; this one would have {0}: use fewer agents or seeds"
    )]
    TooManyRuns(usize),
    #[error(
        "{dir} already holds a sweep or runs: pass --resume to continue it (only the unfinished \
         runs are started), --force to delete its runs and start over, or --out to write elsewhere"
    )]
    Taken { dir: String },
    #[error(
        "{dir} holds a sweep of experiment '{found}', not '{wanted}': resume it with that \
         experiment, or use --out to write elsewhere"
    )]
    OtherExperiment {
        dir: String,
        found: String,
        wanted: String,
    },
    #[error("{run} is being trained by another process now: stop it first (or wait for it)")]
    Busy { run: String },
    #[error(
        "Slurm still has a task for {runs}: starting them again would train them twice. Wait \
         for the tasks to end (`pixel-perfect status {dir}`) or cancel them with scancel, then \
         run this again"
    )]
    Queued { runs: String, dir: String },
    #[error(
        "the path {0} holds a character that a #SBATCH line cannot hold (space, quote, '%', \
         '$', '\\\\', ...): use another --out or working directory for a Slurm sweep"
    )]
    UnscriptablePath(String),
    #[error(
        "{what} \"{name}\" cannot go into a Slurm script's #SBATCH lines: use letters, digits, \
         '.', '_', '-' and '+' only (an experiment is named after its file: rename the file)"
    )]
    UnscriptableName { what: &'static str, name: String },
    #[error("sbatch was not found on PATH: run this on a Slurm login node, or pass --dry-run to print the script")]
    NoSbatch,
    #[error("sbatch refused {script}: {message}")]
    Submit { script: String, message: String },
}

/// Parses `--seeds`: ranges `A-B` (A <= B) and single seeds, comma-separated, each seed once.
pub fn parse_seeds(given: &str) -> Result<Vec<u64>, SweepError> {
    let fail = |problem: String| SweepError::Seeds {
        given: given.to_string(),
        problem,
    };
    let number = |s: &str| -> Result<u64, SweepError> {
        s.trim().parse::<u64>().map_err(|_| {
            fail(format!(
                "'{}' is not a seed (a whole number >= 0)",
                s.trim()
            ))
        })
    };
    let mut seeds: Vec<u64> = Vec::new();
    for item in given.split(',') {
        let item = item.trim();
        if item.is_empty() {
            return Err(fail("an empty item".into()));
        }
        if item.starts_with('-') {
            return Err(fail(format!(
                "'{item}' is not a seed: seeds are whole numbers >= 0 (a range is A-B)"
            )));
        }
        let (first, last) = match item.split_once('-') {
            Some((a, b)) => (number(a)?, number(b)?),
            None => (number(item)?, number(item)?),
        };
        if first > last {
            return Err(fail(format!(
                "the range {item} runs backwards: write {last}-{first}"
            )));
        }
        if last - first >= MAX_RUNS as u64 || seeds.len() as u64 + (last - first) >= MAX_RUNS as u64
        {
            return Err(fail(format!("more than {MAX_RUNS} seeds")));
        }
        for seed in first..=last {
            if seeds.contains(&seed) {
                return Err(fail(format!("seed {seed} is given twice")));
            }
            seeds.push(seed);
        }
    }
    Ok(seeds)
}

/// A Slurm time limit, `[D-]HH:MM:SS`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlurmTime {
    pub seconds: u64,
}

impl SlurmTime {
    pub fn parse(given: &str) -> Result<Self, SweepError> {
        let fail = |problem: &str| SweepError::Time {
            given: given.to_string(),
            problem: problem.to_string(),
        };
        let (days, clock) = match given.split_once('-') {
            Some((d, rest)) => (
                d.parse::<u64>()
                    .map_err(|_| fail("the days are not a number"))?,
                rest,
            ),
            None => (0, given),
        };
        let parts: Vec<&str> = clock.split(':').collect();
        let [h, m, s] = parts[..] else {
            return Err(fail("not hours, minutes and seconds"));
        };
        let field = |v: &str, max: u64, what: &str| -> Result<u64, SweepError> {
            match v.parse::<u64>() {
                Ok(n) if n < max && !v.is_empty() && v.len() <= 3 => Ok(n),
                _ => Err(fail(&format!("the {what} are not a number below {max}"))),
            }
        };
        let seconds = days
            .checked_mul(86_400)
            .and_then(|d| {
                let hms = field(h, 1000, "hours").ok()? * 3600
                    + field(m, 60, "minutes").ok()? * 60
                    + field(s, 60, "seconds").ok()?;
                d.checked_add(hms)
            })
            .ok_or_else(|| fail("not hours, minutes and seconds within range"))?;
        if seconds < MIN_TIME_S {
            return Err(fail(&format!(
                "shorter than {} minutes (each task gets SIGTERM {SIGNAL_LEAD_S} s before it, to \
                 write its checkpoint)",
                MIN_TIME_S / 60
            )));
        }
        Ok(Self { seconds })
    }
}

impl fmt::Display for SlurmTime {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        let (d, rest) = (self.seconds / 86_400, self.seconds % 86_400);
        let (h, m, s) = (rest / 3600, rest % 3600 / 60, rest % 60);
        if d > 0 {
            write!(f, "{d}-{h:02}:{m:02}:{s:02}")
        } else {
            write!(f, "{h:02}:{m:02}:{s:02}")
        }
    }
}

/// A sweep: the experiment, its agents and seeds, and every run with its command. Saved as
/// `sweep.json` in the sweep's directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sweep {
    /// The experiment's name.
    pub experiment: String,
    /// Where it was read from (a file, or `built-in NAME`).
    pub source: String,
    /// What each run's `train --from` is given: the file's absolute path, or the name of a
    /// built-in experiment.
    pub from: String,
    pub agents: Vec<String>,
    pub seeds: Vec<u64>,
    /// `--episodes` given to every run.
    pub episodes: Option<u64>,
    /// `--max-minutes` given to every run.
    pub max_minutes: Option<f64>,
    /// The working directory each run is started in.
    pub workdir: PathBuf,
    /// The runs, agents outer and seeds inner; a Slurm task's index is its run's index.
    pub runs: Vec<SweepRun>,
    /// The jobs this sweep was submitted as, oldest first.
    #[serde(default)]
    pub slurm_jobs: Vec<SlurmJob>,
    /// The sweep's directory (absolute), where the manifest is.
    #[serde(skip)]
    pub dir: PathBuf,
}

/// One run of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRun {
    pub agent: String,
    pub seed: u64,
    /// Its directory, relative to the sweep's: `<agent>/seed-<S>`.
    pub dir: PathBuf,
    /// Episodes the run trains for, after `--episodes`.
    pub episodes: u64,
    /// Emulator frames it stops at, if its config says (sweeps written before this was kept
    /// read as none).
    #[serde(default)]
    pub max_frames: Option<u64>,
    /// Threads the run keeps busy ([`TrainingConfig::threads`]).
    pub threads: usize,
    /// The command that trains it, the program's absolute path first (always with
    /// `--resume`: a run's first start and its continuations are the same command).
    pub command: Vec<String>,
}

impl SweepRun {
    /// `agent/seed-S`.
    pub fn name(&self) -> String {
        format!("{}/seed-{}", self.agent, self.seed)
    }

    /// How long it trains.
    pub fn length(&self) -> RunLength {
        RunLength {
            episodes: self.episodes,
            max_frames: self.max_frames,
        }
    }
}

/// A Slurm job that a sweep was submitted as.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlurmJob {
    pub id: String,
    /// The array's tasks (the indices of the runs it trains), as `--array` gives them.
    pub array: String,
    /// The run (`agent/seed-S`) of each task index, as the job's script has them: a later
    /// `--resume` with other agents or seeds renumbers the sweep's runs, not its jobs' tasks.
    /// (Empty in manifests written before this was kept: the sweep's runs then.)
    #[serde(default)]
    pub runs: Vec<String>,
}

impl SlurmJob {
    /// The name of the run that task `index` of this job trains, in `sweep`.
    pub fn run_of_task(&self, index: usize, sweep: &Sweep) -> Option<String> {
        match self.runs.is_empty() {
            true => sweep.runs.get(index).map(SweepRun::name),
            false => self.runs.get(index).cloned(),
        }
    }
}

/// What a sweep is made of, before it is expanded.
pub struct SweepSpec<'a> {
    pub experiment: &'a Experiment,
    /// What `train --from` is to be given (see [`Sweep::from`]).
    pub from: String,
    /// The agents, in the experiment's order; all of them when empty.
    pub agents: &'a [String],
    pub seeds: &'a [u64],
    pub episodes: Option<u64>,
    pub max_minutes: Option<f64>,
    /// The sweep's directory, absolute.
    pub dir: PathBuf,
    /// This program, absolute.
    pub program: PathBuf,
    /// The working directory, absolute.
    pub workdir: PathBuf,
}

impl Sweep {
    /// Expands agents x seeds into runs, each config resolved (and checked) as `train --from
    /// EXPERIMENT --agent A --seed S [--episodes N]` resolves it.
    pub fn expand(spec: SweepSpec) -> Result<Self> {
        let count = spec.seeds.len()
            * if spec.agents.is_empty() {
                spec.experiment.agents.len()
            } else {
                spec.agents.len()
            };
        if count > MAX_RUNS {
            return Err(SweepError::TooManyRuns(count).into());
        }
        // Checks the names given, and gives the agents in the experiment's order.
        let agents: Vec<String> = spec
            .experiment
            .configs(spec.agents, &Settings::default())?
            .into_iter()
            .map(|(name, _)| name)
            .collect();
        let mut runs = Vec::new();
        for agent in &agents {
            for &seed in spec.seeds {
                let overrides = Settings {
                    seed: Some(seed),
                    episodes: spec.episodes,
                    ..Settings::default()
                };
                let (_, config) = spec
                    .experiment
                    .configs(std::slice::from_ref(agent), &overrides)?
                    .remove(0);
                let dir = PathBuf::from(agent).join(format!("seed-{seed}"));
                let mut command: Vec<String> = vec![
                    spec.program.display().to_string(),
                    "train".into(),
                    "--from".into(),
                    spec.from.clone(),
                    "--agent".into(),
                    agent.clone(),
                    "--seed".into(),
                    seed.to_string(),
                    "--out".into(),
                    spec.dir.join(&dir).display().to_string(),
                ];
                if let Some(n) = spec.episodes {
                    command.extend(["--episodes".into(), n.to_string()]);
                }
                if let Some(m) = spec.max_minutes {
                    command.extend(["--max-minutes".into(), m.to_string()]);
                }
                command.push("--resume".into());
                runs.push(SweepRun {
                    agent: agent.clone(),
                    seed,
                    dir,
                    episodes: config.episodes,
                    max_frames: config.max_frames,
                    threads: config.threads(),
                    command,
                });
            }
        }
        Ok(Self {
            experiment: spec.experiment.name.clone(),
            source: spec.experiment.source.clone(),
            from: spec.from,
            agents,
            seeds: spec.seeds.to_vec(),
            episodes: spec.episodes,
            max_minutes: spec.max_minutes,
            workdir: spec.workdir,
            runs,
            slurm_jobs: Vec::new(),
            dir: spec.dir,
        })
    }

    /// The directory of run `i`, absolute.
    pub fn run_dir(&self, i: usize) -> PathBuf {
        self.dir.join(&self.runs[i].dir)
    }

    /// The most threads a run uses.
    pub fn threads(&self) -> usize {
        self.runs.iter().map(|r| r.threads).max().unwrap_or(1)
    }

    /// Reads the manifest in `dir`, if there is one.
    pub fn read(dir: &Path) -> Result<Option<Self>> {
        let path = dir.join(MANIFEST_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e).with_context(|| format!("could not read {}", path.display())),
        };
        let mut sweep: Sweep = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a sweep manifest", path.display()))?;
        sweep.dir = dir.to_path_buf();
        Ok(Some(sweep))
    }

    /// Deletes what this program wrote in each run's directory (the run's files and its
    /// `train.log`), for `--force`; anything else there is left alone.
    pub fn clear_runs(&self) -> Result<()> {
        for i in 0..self.runs.len() {
            let dir = self.run_dir(i);
            RunDir::new(&dir).clear()?;
            let log = dir.join(LOG_FILE);
            if log.exists() {
                std::fs::remove_file(&log)
                    .with_context(|| format!("could not remove {}", log.display()))?;
            }
        }
        Ok(())
    }

    /// Writes the manifest into the sweep's directory.
    pub fn write(&self) -> Result<()> {
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("could not create {}", self.dir.display()))?;
        let text = serde_json::to_string_pretty(self)?;
        write_atomically(&self.dir.join(MANIFEST_FILE), text.as_bytes())
    }

    /// Checks the sweep's directory for `mode`: refuses one that holds a sweep or runs (new),
    /// another experiment's sweep (resume), and a run that a process trains now. Returns the
    /// indices of the runs to train: all of them, or with resume those not done. Deletes
    /// nothing: with `--force`, [`Sweep::clear_runs`] does, once everything else is checked.
    pub fn prepare(&mut self, mode: crate::run_dir::StartMode) -> Result<Vec<usize>> {
        use crate::run_dir::StartMode;
        let existing = Sweep::read(&self.dir)?;
        let dirs: Vec<PathBuf> = (0..self.runs.len()).map(|i| self.run_dir(i)).collect();
        for (i, dir) in dirs.iter().enumerate() {
            if mode != StartMode::New && RunLock::is_held(dir)? {
                return Err(SweepError::Busy {
                    run: self.runs[i].name(),
                }
                .into());
            }
        }
        if let (Some(existing), false) = (&existing, mode == StartMode::New) {
            let names: Vec<String> = self.runs.iter().map(SweepRun::name).collect();
            let queued: Vec<String> = slurm::queued_runs(existing)
                .into_iter()
                .filter(|(name, _)| names.contains(name))
                .map(|(name, task)| format!("{name} ({task})"))
                .collect();
            if !queued.is_empty() {
                return Err(SweepError::Queued {
                    runs: queued.join(", "),
                    dir: self.dir.display().to_string(),
                }
                .into());
            }
        }
        match mode {
            StartMode::New => {
                let taken = existing.is_some()
                    || dirs
                        .iter()
                        .any(|d| RunDir::new(d).holds_run() || d.join(LOG_FILE).exists());
                if taken {
                    return Err(SweepError::Taken {
                        dir: self.dir.display().to_string(),
                    }
                    .into());
                }
                Ok((0..self.runs.len()).collect())
            }
            StartMode::Force => Ok((0..self.runs.len()).collect()),
            StartMode::Resume => {
                if let Some(existing) = existing {
                    if existing.experiment != self.experiment {
                        return Err(SweepError::OtherExperiment {
                            dir: self.dir.display().to_string(),
                            found: existing.experiment,
                            wanted: self.experiment.clone(),
                        }
                        .into());
                    }
                    // The jobs it was submitted as stay known to `status`, each with its map
                    // of tasks to runs (made from the runs then, for older manifests).
                    self.slurm_jobs = existing.slurm_jobs.clone();
                    for job in &mut self.slurm_jobs {
                        if job.runs.is_empty() {
                            job.runs = existing.runs.iter().map(SweepRun::name).collect();
                        }
                    }
                }
                let mut todo = Vec::new();
                for (i, run) in self.runs.iter().enumerate() {
                    if !RunDir::new(&dirs[i]).is_done(run.length()) {
                        todo.push(i);
                    }
                }
                Ok(todo)
            }
        }
    }
}

mod display;
mod local;
mod progress;
mod requeue;
mod slurm;
#[cfg(test)]
mod tests;

pub use local::*;
pub use progress::*;
pub use requeue::*;
pub use slurm::*;
