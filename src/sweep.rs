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

use std::collections::{HashMap, VecDeque};
use std::fmt;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use indicatif::{HumanDuration, MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::config::{Settings, TrainingConfig};
use crate::experiment::Experiment;
use crate::files::{write_atomically, RunLock};
use crate::metrics::{read_metrics, EpisodeRecord};
use crate::run_dir::RunDir;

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
        "the path {0} holds a character that a #SBATCH line cannot hold (space, quote, '%', \
         '$', '\\\\', ...): use another --out or working directory for a Slurm sweep"
    )]
    UnscriptablePath(String),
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
    /// Threads the run uses: its trajectories per update.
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
}

/// A Slurm job that a sweep was submitted as.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlurmJob {
    pub id: String,
    /// The array's tasks (the indices of the runs it trains), as `--array` gives them.
    pub array: String,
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
                    threads: config.trajectories_per_update,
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

    /// Writes the manifest into the sweep's directory.
    pub fn write(&self) -> Result<()> {
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("could not create {}", self.dir.display()))?;
        let text = serde_json::to_string_pretty(self)?;
        write_atomically(&self.dir.join(MANIFEST_FILE), text.as_bytes())
    }

    /// Makes the sweep's directory ready to run under `mode`: refuses one that holds a sweep
    /// or runs (new), refuses another experiment's sweep (resume), deletes the runs (force).
    /// Returns the indices of the runs to train: all of them, or with resume those not done.
    /// Refuses to touch a run that a process trains now. With `dry_run` nothing is deleted.
    pub fn prepare(
        &mut self,
        mode: crate::run_dir::StartMode,
        dry_run: bool,
    ) -> Result<Vec<usize>> {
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
            StartMode::Force => {
                if !dry_run {
                    for dir in dirs.iter().filter(|d| d.exists()) {
                        std::fs::remove_dir_all(dir)
                            .with_context(|| format!("could not remove {}", dir.display()))?;
                    }
                }
                Ok((0..self.runs.len()).collect())
            }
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
                    // The jobs it was submitted as stay known to `status`.
                    self.slurm_jobs = existing.slurm_jobs;
                }
                let mut todo = Vec::new();
                for (i, run) in self.runs.iter().enumerate() {
                    if completed_episodes(&dirs[i]) < run.episodes {
                        todo.push(i);
                    }
                }
                Ok(todo)
            }
        }
    }
}

/// Complete rows of a run's metrics.csv; 0 when it has none.
fn completed_episodes(dir: &Path) -> u64 {
    read_metrics(&RunDir::new(dir).metrics()).map_or(0, |rows| rows.len() as u64)
}

/// Where a run stands.
#[derive(Debug, Clone, PartialEq)]
pub enum RunState {
    /// Nothing trained yet.
    NotStarted,
    /// A process trains it now (its lock is held).
    Running,
    /// Its metrics have all its episodes.
    Done,
    /// Stopped before the end (Ctrl-C, SIGTERM, --max-minutes, a kill): continue with --resume.
    Stopped,
    /// Its last attempt ended with this error (from its train.log).
    Failed(String),
}

impl fmt::Display for RunState {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        match self {
            RunState::NotStarted => f.write_str("not started"),
            RunState::Running => f.write_str("running"),
            RunState::Done => f.write_str("done"),
            RunState::Stopped => f.write_str("stopped"),
            RunState::Failed(_) => f.write_str("failed"),
        }
    }
}

/// A run's progress, from its directory.
#[derive(Debug, Clone, PartialEq)]
pub struct RunProgress {
    pub episodes: u64,
    /// Its episodes in all; `None` when neither the sweep nor its config.json says.
    pub total: Option<u64>,
    pub frames: u64,
    /// Mean total reward of the last 100 episodes.
    pub recent_reward: Option<f32>,
    pub state: RunState,
}

/// Reads where the run in `dir` stands; `total` is its number of episodes if known (else
/// its config.json's).
pub fn run_progress(dir: &Path, total: Option<u64>) -> Result<RunProgress> {
    let run = RunDir::new(dir);
    let rows: Vec<EpisodeRecord> = if run.metrics().exists() {
        read_metrics(&run.metrics())?
    } else {
        Vec::new()
    };
    let total = match total {
        Some(n) => Some(n),
        None if run.config().exists() => Some(TrainingConfig::read(&run.config())?.episodes),
        None => None,
    };
    let episodes = rows.len() as u64;
    let last = rows.iter().rev().take(100);
    let recent_reward = (!rows.is_empty())
        .then(|| last.clone().map(|r| r.total_reward).sum::<f32>() / last.count() as f32);
    let state = if RunLock::is_held(dir)? {
        RunState::Running
    } else if total.is_some_and(|t| episodes >= t) {
        RunState::Done
    } else if let Some(error) = last_error(&dir.join(LOG_FILE)) {
        RunState::Failed(error)
    } else if run.holds_run() {
        RunState::Stopped
    } else {
        RunState::NotStarted
    };
    Ok(RunProgress {
        episodes,
        total,
        frames: rows.last().map_or(0, |r| r.total_frames),
        recent_reward,
        state,
    })
}

/// The lines of the last attempt in a run's train.log.
fn last_attempt(log: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    let start = lines
        .iter()
        .rposition(|l| l.starts_with(ATTEMPT_MARK))
        .map_or(0, |i| i + 1);
    lines[start..].iter().map(|l| l.to_string()).collect()
}

/// The error the last attempt in `log` ended with (`error: ...` and what follows), if any.
fn last_error(log: &Path) -> Option<String> {
    let lines = last_attempt(log);
    let at = lines.iter().rposition(|l| l.starts_with("error: "))?;
    Some(lines[at..].join("\n"))
}

/// The last `n` lines of the last attempt in `log`.
fn log_tail(log: &Path, n: usize) -> Vec<String> {
    let lines = last_attempt(log);
    let skip = lines.len().saturating_sub(n);
    lines.into_iter().skip(skip).collect()
}

/// The counts of Ctrl-C (SIGINT) and SIGTERM this process received; [`run_local`] passes each
/// on to every run it has going.
#[derive(Clone, Copy)]
pub struct Signals {
    pub ctrl_c: &'static AtomicUsize,
    pub terminate: &'static AtomicUsize,
}

impl Signals {
    fn received(&self) -> (usize, usize) {
        (
            self.ctrl_c.load(Ordering::SeqCst),
            self.terminate.load(Ordering::SeqCst),
        )
    }
}

/// How a run ended under [`run_local`].
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Done,
    /// Stopped before its last episode: on a signal or after --max-minutes.
    Stopped,
    /// Never started: the sweep was stopped first.
    NotStarted,
    /// Failed: how it exited and the last lines of its log.
    Failed(String),
}

/// What [`run_local`] did: each run's outcome, by index.
#[derive(Debug, Clone)]
pub struct LocalReport {
    pub outcomes: Vec<(usize, Outcome)>,
    /// Ctrl-C was pressed twice: the runs were told to quit at once.
    pub quit: bool,
}

impl LocalReport {
    pub fn count(&self, wanted: fn(&Outcome) -> bool) -> usize {
        self.outcomes.iter().filter(|(_, o)| wanted(o)).count()
    }
}

/// A run being trained by a child process.
struct Running {
    index: usize,
    child: Child,
    tail: MetricsTail,
    bar: Option<ProgressBar>,
    /// Ctrl-Cs and SIGTERMs passed on to it so far.
    sent: (usize, usize),
}

/// Trains the runs `todo` of `sweep`, each as a process of its command, `jobs` at a time,
/// showing the whole sweep (live on a terminal when `live`, else plain lines). Every Ctrl-C
/// and SIGTERM this process receives is passed on to each running run (a run stops after its
/// update with a checkpoint written; a second Ctrl-C makes it quit at once); no run starts
/// after the first. A run that fails is reported with the end of its log and the others go on.
pub fn run_local(
    sweep: &Sweep,
    todo: &[usize],
    jobs: usize,
    live: bool,
    signals: Signals,
) -> Result<LocalReport> {
    let mut board = Board::new(sweep, todo, live);
    let mut waiting: VecDeque<usize> = todo.iter().copied().collect();
    let mut running: Vec<Running> = Vec::new();
    let mut outcomes: Vec<(usize, Outcome)> = Vec::new();
    let mut announced = false;
    loop {
        let (ctrl_c, terminate) = signals.received();
        let stopping = ctrl_c + terminate > 0;
        if stopping && !announced {
            announced = true;
            let how = if ctrl_c > 0 { "Ctrl-C" } else { "SIGTERM" };
            board.event(&format!(
                "{how}: stopping; every running run stops after its current update and writes a \
                 checkpoint{}{}",
                if ctrl_c > 0 {
                    " (Ctrl-C again to quit at once)"
                } else {
                    ""
                },
                if waiting.is_empty() {
                    String::new()
                } else {
                    format!("; {} waiting run(s) not started", waiting.len())
                }
            ));
            outcomes.extend(waiting.drain(..).map(|i| (i, Outcome::NotStarted)));
        }
        if ctrl_c == 2 && !running.is_empty() && running.iter().all(|r| r.sent.0 < 2) {
            board.event("Ctrl-C again: every run quits at once, without a checkpoint");
        }
        for run in &mut running {
            forward(run, ctrl_c, terminate);
        }
        while !stopping && running.len() < jobs {
            let Some(index) = waiting.pop_front() else {
                break;
            };
            match start(sweep, index) {
                Ok(child) => {
                    let bar = board.start(sweep, index, child.id());
                    running.push(Running {
                        index,
                        child,
                        tail: MetricsTail::new(RunDir::new(sweep.run_dir(index)).metrics()),
                        bar,
                        sent: (0, 0),
                    });
                }
                Err(e) => {
                    let message = format!("{e:#}");
                    board.failed(&sweep.runs[index].name(), &message, &[], None);
                    outcomes.push((index, Outcome::Failed(message)));
                }
            }
        }
        let mut still = Vec::new();
        for mut run in running.drain(..) {
            run.tail.poll();
            let status = run
                .child
                .try_wait()
                .with_context(|| format!("waiting for {}", sweep.runs[run.index].name()))?;
            match status {
                None => {
                    board.update(&run);
                    still.push(run);
                }
                Some(status) => {
                    run.tail.poll();
                    let outcome = classify(sweep, &run, status, stopping);
                    board.finish(sweep, &run, &outcome);
                    outcomes.push((run.index, outcome));
                }
            }
        }
        running = still;
        board.tick(sweep, &running, waiting.len(), &outcomes);
        if running.is_empty() && waiting.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    board.close(sweep, &outcomes);
    outcomes.sort_by_key(|(i, _)| *i);
    Ok(LocalReport {
        outcomes,
        quit: signals.received().0 >= 2,
    })
}

/// Starts run `index`: its command, in its own process group (so that a terminal's Ctrl-C
/// reaches only the sweep, which passes it on), its output appended to its train.log.
fn start(sweep: &Sweep, index: usize) -> Result<Child> {
    let run = &sweep.runs[index];
    let dir = sweep.run_dir(index);
    std::fs::create_dir_all(&dir).with_context(|| format!("could not create {}", dir.display()))?;
    let log_path = dir.join(LOG_FILE);
    let mut log = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("could not open {}", log_path.display()))?;
    writeln!(
        log,
        "{ATTEMPT_MARK}started by `sweep` (pid {}): {} ==",
        std::process::id(),
        run.command.join(" ")
    )
    .with_context(|| format!("could not write {}", log_path.display()))?;
    let mut command = Command::new(&run.command[0]);
    command
        .args(&run.command[1..])
        .current_dir(&sweep.workdir)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log);
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        command.process_group(0);
    }
    command
        .spawn()
        .with_context(|| format!("could not start {}", run.command[0]))
}

/// Passes on to a run the Ctrl-Cs and SIGTERMs it has not been sent yet.
fn forward(run: &mut Running, ctrl_c: usize, terminate: usize) {
    #[cfg(unix)]
    {
        use nix::sys::signal::{kill, Signal};
        use nix::unistd::Pid;
        let pid = Pid::from_raw(run.child.id() as i32);
        while run.sent.0 < ctrl_c {
            let _ = kill(pid, Signal::SIGINT);
            run.sent.0 += 1;
        }
        while run.sent.1 < terminate {
            let _ = kill(pid, Signal::SIGTERM);
            run.sent.1 += 1;
        }
    }
    #[cfg(not(unix))]
    if ctrl_c + terminate > run.sent.0 + run.sent.1 {
        let _ = run.child.kill();
        run.sent = (ctrl_c, terminate);
    }
}

fn classify(sweep: &Sweep, run: &Running, status: ExitStatus, stopping: bool) -> Outcome {
    let total = sweep.runs[run.index].episodes;
    let episodes = completed_episodes(&sweep.run_dir(run.index));
    if status.success() {
        return if episodes >= total {
            Outcome::Done
        } else {
            Outcome::Stopped
        };
    }
    // Stopped on the way: a second Ctrl-C (exit 130), or a signal that came before the run
    // had its handlers in place.
    if stopping && (status.code() == Some(130) || killed_by_stop_signal(status)) {
        return Outcome::Stopped;
    }
    let log = sweep.run_dir(run.index).join(LOG_FILE);
    let mut lines = vec![describe(status)];
    lines.extend(log_tail(&log, 6));
    Outcome::Failed(lines.join("\n"))
}

#[cfg(unix)]
fn killed_by_stop_signal(status: ExitStatus) -> bool {
    use std::os::unix::process::ExitStatusExt;
    matches!(status.signal(), Some(s) if s == nix::libc::SIGINT || s == nix::libc::SIGTERM)
}

#[cfg(not(unix))]
fn killed_by_stop_signal(_: ExitStatus) -> bool {
    false
}

fn describe(status: ExitStatus) -> String {
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        if let Some(signal) = status.signal() {
            return format!("killed by signal {signal}");
        }
    }
    match status.code() {
        Some(code) => format!("exit status {code}"),
        None => "exited".to_string(),
    }
}

/// Follows a run's metrics.csv as it grows: the rows appended since the last look, read
/// whole lines at a time; starts over when the file is replaced (a resumed run rewrites it).
struct MetricsTail {
    path: PathBuf,
    offset: u64,
    identity: Option<(u64, u64)>,
    episodes: u64,
    frames: u64,
    recent: VecDeque<f32>,
    /// When and at which frame count it was first seen, for frames/s.
    first: Option<(Instant, u64)>,
    latest: Option<Instant>,
}

impl MetricsTail {
    fn new(path: PathBuf) -> Self {
        Self {
            path,
            offset: 0,
            identity: None,
            episodes: 0,
            frames: 0,
            recent: VecDeque::new(),
            first: None,
            latest: None,
        }
    }

    fn poll(&mut self) {
        let Ok(mut file) = File::open(&self.path) else {
            return;
        };
        let Ok(meta) = file.metadata() else {
            return;
        };
        let identity = file_identity(&meta);
        if Some(identity) != self.identity || meta.len() < self.offset {
            self.identity = Some(identity);
            self.offset = 0;
            self.recent.clear();
        }
        if meta.len() == self.offset || file.seek(SeekFrom::Start(self.offset)).is_err() {
            return;
        }
        let mut bytes = Vec::new();
        if file.read_to_end(&mut bytes).is_err() {
            return;
        }
        let Some(end) = bytes.iter().rposition(|&b| b == b'\n') else {
            return;
        };
        self.offset += end as u64 + 1;
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .from_reader(&bytes[..=end]);
        for record in reader.deserialize::<EpisodeRecord>().flatten() {
            self.episodes = record.episode;
            self.frames = record.total_frames;
            if self.recent.len() == 100 {
                self.recent.pop_front();
            }
            self.recent.push_back(record.total_reward);
            let now = Instant::now();
            self.first.get_or_insert((now, record.total_frames));
            self.latest = Some(now);
        }
    }

    fn recent_reward(&self) -> Option<f32> {
        (!self.recent.is_empty())
            .then(|| self.recent.iter().sum::<f32>() / self.recent.len() as f32)
    }

    fn frames_per_s(&self) -> Option<f64> {
        let (t0, f0) = self.first?;
        let seconds = self.latest?.duration_since(t0).as_secs_f64();
        (seconds > 1.0).then(|| (self.frames - f0.min(self.frames)) as f64 / seconds)
    }
}

#[cfg(unix)]
fn file_identity(meta: &std::fs::Metadata) -> (u64, u64) {
    use std::os::unix::fs::MetadataExt;
    (meta.dev(), meta.ino())
}

#[cfg(not(unix))]
fn file_identity(_: &std::fs::Metadata) -> (u64, u64) {
    (0, 0)
}

/// The display of a whole local sweep: on a terminal a line for the sweep and a bar per
/// running run; otherwise plain lines, for events and every [`PLAIN_EVERY`].
struct Board {
    multi: Option<MultiProgress>,
    header: Option<ProgressBar>,
    started: Instant,
    last_plain: Instant,
    /// Episodes of every run of the sweep when it started, and their sum.
    start_episodes: HashMap<usize, u64>,
    start_total: u64,
    /// Every run's episodes in all, for the ETA.
    total_episodes: u64,
}

const PLAIN_EVERY: Duration = Duration::from_secs(15);

impl Board {
    fn new(sweep: &Sweep, todo: &[usize], live: bool) -> Self {
        let multi = live.then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stderr()));
        let header = multi.as_ref().map(|m| {
            let bar = m.add(ProgressBar::new_spinner());
            bar.set_style(ProgressStyle::with_template("{msg}").expect("valid template"));
            bar
        });
        let start_episodes: HashMap<usize, u64> = (0..sweep.runs.len())
            .map(|i| (i, completed_episodes(&sweep.run_dir(i))))
            .collect();
        let start_total = start_episodes.values().sum();
        let board = Self {
            multi,
            header,
            started: Instant::now(),
            last_plain: Instant::now(),
            start_episodes,
            start_total,
            total_episodes: sweep.runs.iter().map(|r| r.episodes).sum(),
        };
        let done = sweep.runs.len() - todo.len();
        board.event(&format!(
            "sweep {}: {} runs ({} agent(s) x {} seed(s)) in {}{}",
            sweep.experiment,
            sweep.runs.len(),
            sweep.agents.len(),
            sweep.seeds.len(),
            sweep.dir.display(),
            if done > 0 {
                format!(", {done} already done")
            } else {
                String::new()
            }
        ));
        board
    }

    fn event(&self, line: &str) {
        match &self.multi {
            Some(multi) => {
                let _ = multi.println(line);
            }
            None => eprintln!("{line}"),
        }
    }

    fn start(&self, sweep: &Sweep, index: usize, pid: u32) -> Option<ProgressBar> {
        let run = &sweep.runs[index];
        let log = sweep.run_dir(index).join(LOG_FILE);
        self.event(&format!(
            "{}: started (pid {pid}), output in {}",
            run.name(),
            log.display()
        ));
        self.multi.as_ref().map(|multi| {
            let bar = multi.add(ProgressBar::new(run.episodes));
            bar.set_style(
                ProgressStyle::with_template("{prefix:>18} [{bar:30}] {pos}/{len} ep | {msg}")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            bar.set_prefix(run.name());
            bar.set_position(self.start_episodes.get(&index).copied().unwrap_or(0));
            bar.set_message("starting");
            bar
        })
    }

    fn update(&self, run: &Running) {
        if let Some(bar) = &run.bar {
            bar.set_position(run.tail.episodes);
            bar.set_message(run_message(&run.tail));
        }
    }

    fn finish(&self, sweep: &Sweep, run: &Running, outcome: &Outcome) {
        if let (Some(bar), Some(multi)) = (&run.bar, &self.multi) {
            bar.finish_and_clear();
            multi.remove(bar);
        }
        let name = sweep.runs[run.index].name();
        let total = sweep.runs[run.index].episodes;
        let reward = run
            .tail
            .recent_reward()
            .map_or(String::new(), |r| format!(", reward(100) {r:+.2}"));
        match outcome {
            Outcome::Done => self.event(&format!(
                "{name}: done: {total} episodes, {} frames{reward}",
                run.tail.frames
            )),
            Outcome::Stopped => self.event(&format!(
                "{name}: stopped after {} of {total} episodes, checkpoint written",
                run.tail.episodes
            )),
            Outcome::Failed(message) => {
                let log = sweep.run_dir(run.index).join(LOG_FILE);
                let mut lines = message.lines();
                let how = lines.next().unwrap_or("failed");
                let rest: Vec<&str> = lines.collect();
                self.failed(&name, how, &rest, Some(&log));
            }
            Outcome::NotStarted => {}
        }
    }

    fn failed(&self, name: &str, how: &str, lines: &[&str], log: Option<&Path>) {
        let mut text = format!("{name}: FAILED ({how})");
        for line in lines {
            text.push_str(&format!("\n    {line}"));
        }
        if let Some(log) = log {
            text.push_str(&format!("\n    whole output: {}", log.display()));
        }
        self.event(&text);
    }

    /// The sweep's line: runs done / running / waiting / failed, episodes, ETA.
    fn summary(
        &self,
        sweep: &Sweep,
        running: &[Running],
        waiting: usize,
        outcomes: &[(usize, Outcome)],
    ) -> String {
        let done = sweep.runs.len() - running.len() - waiting - outcomes.len()
            + outcomes.iter().filter(|(_, o)| *o == Outcome::Done).count();
        let failed = outcomes
            .iter()
            .filter(|(_, o)| matches!(o, Outcome::Failed(_)))
            .count();
        let stopped = outcomes
            .iter()
            .filter(|(_, o)| matches!(o, Outcome::Stopped | Outcome::NotStarted))
            .count();
        // Episodes of every run now: the running ones from their metrics, the others as they
        // ended or began.
        let mut now: HashMap<usize, u64> = self.start_episodes.clone();
        for (i, outcome) in outcomes {
            if *outcome == Outcome::Done {
                now.insert(*i, sweep.runs[*i].episodes);
            }
        }
        for run in running {
            now.insert(run.index, run.tail.episodes);
        }
        let episodes: u64 = now.values().sum();
        let gained = episodes.saturating_sub(self.start_total);
        let seconds = self.started.elapsed().as_secs_f64();
        let eta = if gained > 0 && !running.is_empty() {
            let remaining = self.total_episodes.saturating_sub(episodes) as f64;
            let eta = Duration::from_secs_f64(remaining * seconds / gained as f64);
            format!("ETA {}", HumanDuration(eta))
        } else {
            "ETA -".to_string()
        };
        let mut line = format!(
            "sweep {}: {done} done, {} running, {waiting} waiting",
            sweep.experiment,
            running.len()
        );
        if stopped > 0 {
            line.push_str(&format!(", {stopped} stopped"));
        }
        if failed > 0 {
            line.push_str(&format!(", {failed} failed"));
        }
        line.push_str(&format!(
            " | {episodes}/{} episodes | {eta}",
            self.total_episodes
        ));
        line
    }

    fn tick(
        &mut self,
        sweep: &Sweep,
        running: &[Running],
        waiting: usize,
        outcomes: &[(usize, Outcome)],
    ) {
        let line = self.summary(sweep, running, waiting, outcomes);
        match &self.header {
            Some(header) => header.set_message(line),
            None if self.last_plain.elapsed() >= PLAIN_EVERY && !running.is_empty() => {
                eprintln!("{line}");
                for run in running {
                    eprintln!(
                        "  {}: episode {}/{} | {}",
                        sweep.runs[run.index].name(),
                        run.tail.episodes,
                        sweep.runs[run.index].episodes,
                        run_message(&run.tail)
                    );
                }
                self.last_plain = Instant::now();
            }
            None => {}
        }
    }

    fn close(&self, sweep: &Sweep, outcomes: &[(usize, Outcome)]) {
        let line = self.summary(sweep, &[], 0, outcomes);
        let line = match line.rsplit_once(" | ETA") {
            Some((head, _)) => format!("{head} | took {}", HumanDuration(self.started.elapsed())),
            None => line,
        };
        if let Some(header) = &self.header {
            header.finish_and_clear();
        }
        self.event(&line);
    }
}

fn run_message(tail: &MetricsTail) -> String {
    let reward = tail
        .recent_reward()
        .map_or("reward(100) -".to_string(), |r| {
            format!("reward(100) {r:+6.2}")
        });
    match tail.frames_per_s() {
        Some(fps) => format!("{reward} | {fps:>6.0} frames/s"),
        None => reward,
    }
}

/// How a sweep is submitted to Slurm.
#[derive(Debug, Clone, Default)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    pub time: Option<SlurmTime>,
    /// At most this many tasks at once (`--array=...%N`).
    pub throttle: Option<usize>,
}

/// Checks a `--partition`: it is written into the script.
pub fn check_partition(partition: &str) -> Result<(), SweepError> {
    let ok = !partition.is_empty()
        && partition.split(',').all(|p| {
            !p.is_empty()
                && p.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        });
    if ok {
        Ok(())
    } else {
        Err(SweepError::Partition(partition.to_string()))
    }
}

/// `0-3,5,7-9`: the indices as Slurm's `--array` gives them.
pub fn array_spec(indices: &[usize]) -> String {
    let mut sorted = indices.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < sorted.len() {
        let mut j = i;
        while j + 1 < sorted.len() && sorted[j + 1] == sorted[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            sorted[i].to_string()
        } else {
            format!("{}-{}", sorted[i], sorted[j])
        });
        i = j + 1;
    }
    parts.join(",")
}

/// The indices an `--array` spec names (as [`array_spec`] writes them).
pub fn array_indices(spec: &str) -> Vec<usize> {
    let spec = spec.split('%').next().unwrap_or("");
    let mut out = Vec::new();
    for part in spec.split(',') {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
                    out.extend(a..=b);
                }
            }
            None => out.extend(part.parse::<usize>().ok()),
        }
    }
    out
}

/// Quotes `s` for the shell, in single quotes.
fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/-_.,:=+@".contains(c))
    {
        return s.to_string();
    }
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// A path for an `#SBATCH` line, which takes no quoting.
fn sbatch_path(path: &Path) -> Result<String, SweepError> {
    let text = path.display().to_string();
    if text
        .chars()
        .any(|c| c.is_whitespace() || "\"'%$\\`#".contains(c))
    {
        return Err(SweepError::UnscriptablePath(text));
    }
    Ok(text)
}

/// The sbatch script of `sweep`: a job array whose tasks `tasks` (indices into its runs) each
/// run `train ... --resume` for their run, `exec`ed so that the SIGTERM of a preemption, a
/// requeue or the time limit reaches the training process itself.
pub fn slurm_script(sweep: &Sweep, tasks: &[usize], options: &SlurmOptions) -> Result<String> {
    let dir = sbatch_path(&sweep.dir)?;
    sbatch_path(&sweep.workdir)?;
    let mut array = array_spec(tasks);
    if let Some(n) = options.throttle {
        array.push_str(&format!("%{n}"));
    }
    let mut s = String::new();
    let seeds = sweep
        .seeds
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(",");
    s.push_str("#!/bin/bash\n");
    s.push_str(&format!(
        "# Pixel Perfect sweep of {} ({}): agents {}, seeds {seeds}.\n",
        sweep.experiment,
        sweep.source,
        sweep.agents.join(",")
    ));
    s.push_str(
        "# A task per run (agent x seed), each `pixel-perfect train ... --resume` into its own run\n\
         # directory. Written by `pixel-perfect sweep --slurm`; `pixel-perfect status DIR` shows\n\
         # the runs and their tasks.\n",
    );
    s.push_str(&format!("#SBATCH --job-name=pp-{}\n", sweep.experiment));
    s.push_str(&format!("#SBATCH --array={array}\n"));
    s.push_str("#SBATCH --ntasks=1\n");
    s.push_str(&format!("#SBATCH --cpus-per-task={}\n", sweep.threads()));
    if let Some(partition) = &options.partition {
        s.push_str(&format!("#SBATCH --partition={partition}\n"));
    }
    if let Some(time) = options.time {
        s.push_str(&format!("#SBATCH --time={time}\n"));
    }
    s.push_str("#SBATCH --requeue\n");
    s.push_str(&format!("#SBATCH --signal=B:TERM@{SIGNAL_LEAD_S}\n"));
    s.push_str("#SBATCH --open-mode=append\n");
    s.push_str(&format!(
        "#SBATCH --output={dir}/{SLURM_OUTPUT_DIR}/%A_%a.out\n"
    ));
    s.push_str(
        "#\n\
         # A preemption, `scontrol requeue` and the time limit (--signal: SIGTERM that many\n\
         # seconds before it) send the batch shell SIGTERM. The shell is replaced by the program\n\
         # (exec), so the program gets it: it stops after its current update, writes a\n\
         # checkpoint and exits; a requeued task (--requeue) resumes from that checkpoint.\n\
         set -eu\n",
    );
    s.push_str(
        "case \"${SLURM_ARRAY_TASK_ID:?submit this script with sbatch: it is a job array}\" in\n",
    );
    for (i, run) in sweep.runs.iter().enumerate() {
        s.push_str(&format!(
            "  {i}) agent={} seed={} ;;\n",
            run.agent, run.seed
        ));
    }
    s.push_str(&format!(
        "  *) echo \"task $SLURM_ARRAY_TASK_ID: this sweep has tasks 0-{} only\" >&2; exit 2 ;;\n\
         esac\n",
        sweep.runs.len().saturating_sub(1)
    ));
    s.push_str(&format!(
        "run={}/\"$agent/seed-$seed\"\n",
        shell_quote(&dir)
    ));
    s.push_str("mkdir -p \"$run\"\n");
    s.push_str(&format!(
        "cd {}\n",
        shell_quote(&sweep.workdir.display().to_string())
    ));
    s.push_str(&format!(
        "echo \"{ATTEMPT_MARK}Slurm job ${{SLURM_ARRAY_JOB_ID:-?}}_$SLURM_ARRAY_TASK_ID (restart \
         ${{SLURM_RESTART_COUNT:-0}}) on $(hostname) at $(date): $agent seed $seed ==\" >>\"$run/{LOG_FILE}\"\n"
    ));
    // The command of run 0, with its agent, seed and directory made the task's.
    let first = &sweep.runs[0].command;
    let mut args: Vec<String> = Vec::new();
    let mut k = 0;
    while k < first.len() {
        let arg = &first[k];
        let value = first.get(k + 1);
        match (arg.as_str(), value) {
            ("--agent", Some(_)) => args.extend(["--agent".into(), "\"$agent\"".into()]),
            ("--seed", Some(_)) => args.extend(["--seed".into(), "\"$seed\"".into()]),
            ("--out", Some(_)) => args.extend(["--out".into(), "\"$run\"".into()]),
            _ => {
                args.push(shell_quote(arg));
                k += 1;
                continue;
            }
        }
        k += 2;
    }
    s.push_str(&format!(
        "exec {} >>\"$run/{LOG_FILE}\" 2>&1\n",
        args.join(" ")
    ));
    Ok(s)
}

/// Submits the script at `script` with `sbatch`; returns the job id.
pub fn submit(script: &Path) -> Result<String> {
    let output = match Command::new("sbatch")
        .arg("--parsable")
        .arg(script)
        .output()
    {
        Ok(output) => output,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(SweepError::NoSbatch.into())
        }
        Err(e) => return Err(e).context("could not run sbatch"),
    };
    let stdout = String::from_utf8_lossy(&output.stdout);
    let id = stdout.trim().split(';').next().unwrap_or("").to_string();
    if !output.status.success() || id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        return Err(SweepError::Submit {
            script: script.display().to_string(),
            message: format!(
                "{} {}",
                String::from_utf8_lossy(&output.stderr).trim(),
                stdout.trim()
            )
            .trim()
            .to_string(),
        }
        .into());
    }
    Ok(id)
}

/// The Slurm state of each run of `sweep` (by index) in the latest job that has its task:
/// from `squeue` while the task is queued or running, else from `sacct` where accounting is
/// on. `None` when `squeue` is not installed or the sweep was never submitted.
pub fn slurm_states(sweep: &Sweep) -> Option<HashMap<usize, String>> {
    if sweep.slurm_jobs.is_empty() {
        return None;
    }
    let ids: Vec<&str> = sweep.slurm_jobs.iter().map(|j| j.id.as_str()).collect();
    let squeue = Command::new("squeue")
        .args(["-h", "-r", "-o", "%i|%T", "-j", &ids.join(",")])
        .stderr(Stdio::null())
        .output()
        .ok()?;
    let mut by_task: HashMap<String, String> = HashMap::new();
    let mut parse = |text: &[u8]| {
        for line in String::from_utf8_lossy(text).lines() {
            if let Some((task, state)) = line.trim().split_once('|') {
                let state = state.split_whitespace().next().unwrap_or("").to_string();
                by_task.entry(task.to_string()).or_insert(state);
            }
        }
    };
    parse(&squeue.stdout);
    if let Ok(sacct) = Command::new("sacct")
        .args(["-n", "-X", "-P", "-o", "JobID,State", "-j", &ids.join(",")])
        .stderr(Stdio::null())
        .output()
    {
        if sacct.status.success() {
            parse(&sacct.stdout);
        }
    }
    let mut states = HashMap::new();
    for job in &sweep.slurm_jobs {
        for index in array_indices(&job.array) {
            let state = by_task
                .get(&format!("{}_{index}", job.id))
                .cloned()
                .unwrap_or_else(|| "ended".to_string());
            // Later jobs replace earlier ones.
            states.insert(index, format!("{}_{index} {state}", job.id));
        }
    }
    Some(states)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_are_ranges_and_lists_each_once() {
        assert_eq!(parse_seeds("0-4").unwrap(), vec![0, 1, 2, 3, 4]);
        assert_eq!(parse_seeds("0,3,7").unwrap(), vec![0, 3, 7]);
        assert_eq!(parse_seeds(" 5 , 1-2 ").unwrap(), vec![5, 1, 2]);
        assert_eq!(parse_seeds("9").unwrap(), vec![9]);
        for (bad, says) in [
            ("4-0", "backwards"),
            ("0,0", "seed 0 is given twice"),
            ("0-3,2", "seed 2 is given twice"),
            ("", "empty"),
            ("1,,2", "empty"),
            ("a", "'a' is not a seed"),
            ("-1", "'' is not a seed"),
            ("0-100000", "more than"),
            ("1.5", "not a seed"),
        ] {
            let message = parse_seeds(bad).unwrap_err().to_string();
            assert!(message.contains(says), "{bad}: {message}");
            assert!(message.contains("--seeds"), "{message}");
        }
    }

    #[test]
    fn times_are_hours_minutes_seconds() {
        assert_eq!(SlurmTime::parse("01:00:00").unwrap().seconds, 3600);
        assert_eq!(
            SlurmTime::parse("2-00:30:00").unwrap().seconds,
            2 * 86_400 + 1800
        );
        assert_eq!(
            SlurmTime::parse("48:00:00").unwrap().to_string(),
            "2-00:00:00"
        );
        assert_eq!(
            SlurmTime::parse("00:05:00").unwrap().to_string(),
            "00:05:00"
        );
        for bad in [
            "1h",
            "00:04:59",
            "10:60:00",
            "1:2",
            "",
            "x-01:00:00",
            "1:00:00:00",
        ] {
            assert!(SlurmTime::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn array_specs_round_trip() {
        assert_eq!(array_spec(&[0, 1, 2, 3]), "0-3");
        assert_eq!(array_spec(&[3, 1, 5, 6, 7]), "1,3,5-7");
        assert_eq!(array_indices("1,3,5-7%2"), vec![1, 3, 5, 6, 7]);
        assert_eq!(array_indices(&array_spec(&[0, 2, 3])), vec![0, 2, 3]);
    }

    #[test]
    fn shell_quoting_keeps_words_whole() {
        assert_eq!(shell_quote("/a/b-c.toml"), "/a/b-c.toml");
        assert_eq!(shell_quote("it's here"), r"'it'\''s here'");
        assert!(sbatch_path(Path::new("/a b")).is_err());
        assert!(check_partition("debug,gpu-1").is_ok());
        assert!(check_partition("a b").is_err());
    }
}
