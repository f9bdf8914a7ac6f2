//! `sweep EXPERIMENT --seeds 0-4`: an experiment's agents times seeds, each an ordinary
//! `train` run in DIR/<agent>/seed-<S>, run here a few at a time or submitted to Slurm.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use pixel_perfect::experiment;
use pixel_perfect::files::RunLock;
use pixel_perfect::run_dir::StartMode;
use pixel_perfect::sweep::{
    check_partition, parse_seeds, run_local, sbatch_found, slurm_script, submit, Outcome, SlurmJob,
    SlurmOptions, SlurmTime, Sweep, SweepError, SweepSpec, SCRIPT_FILE, SLURM_OUTPUT_DIR,
};

use super::{check_minutes, cores, experiments_dir, sweep_signals};

#[derive(clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// Experiment name (a file in experiments/) or the path of an experiment file.
    experiment: String,
    /// Seeds: a range (0-4), a list (0,3,7) or both (0-2,9); each run is one agent and one seed.
    #[arg(long, value_name = "SEEDS")]
    seeds: String,
    /// Only these agents (comma-separated) [default: every agent of the experiment].
    #[arg(long, value_delimiter = ',')]
    agents: Vec<String>,
    /// Episodes of every run [default: the experiment's].
    #[arg(long, value_name = "N")]
    episodes: Option<u64>,
    /// Each run stops cleanly (checkpoint written) once it has trained this many minutes in
    /// all, its earlier processes counted; continue with --resume and a larger M.
    #[arg(long, value_name = "M")]
    max_minutes: Option<f64>,
    /// The sweep's directory; runs go in DIR/<agent>/seed-<S> [default:
    /// artifacts/sweeps/<experiment>].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Runs at a time [default: the cores divided by the threads of one run]; with --slurm,
    /// the most tasks of the array that run at once [default: no limit].
    #[arg(long, value_name = "J")]
    jobs: Option<usize>,
    /// Continue the sweep: start only its unfinished runs, each from its last checkpoint.
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Delete the sweep's runs and start over.
    #[arg(long)]
    force: bool,
    /// Submit the sweep to Slurm as a job array, a task per run, instead of running it here.
    #[arg(long)]
    slurm: bool,
    /// The Slurm partition to submit to [default: the cluster's].
    #[arg(long, requires = "slurm", value_name = "P")]
    partition: Option<String>,
    /// The time limit of each task, HH:MM:SS or D-HH:MM:SS [default: the partition's]; a task
    /// gets SIGTERM 2 minutes before it and writes its checkpoint.
    #[arg(long, requires = "slurm", value_name = "HH:MM:SS")]
    time: Option<String>,
    /// Print the batch script; write and submit nothing.
    #[arg(long, requires = "slurm")]
    dry_run: bool,
}

pub fn run(args: Args) -> Result<()> {
    let seeds = parse_seeds(&args.seeds)?;
    check_minutes(args.max_minutes)?;
    if args.jobs == Some(0) {
        return Err(SweepError::Jobs.into());
    }
    let options = SlurmOptions {
        partition: args.partition.clone(),
        time: args.time.as_deref().map(SlurmTime::parse).transpose()?,
        throttle: args.jobs,
    };
    if let Some(partition) = &options.partition {
        check_partition(partition)?;
    }
    let experiment = experiment::load(&args.experiment, experiments_dir())?;
    // Each run is started with --from: the file's absolute path, so that it names the same
    // file from any working directory, or the built-in experiment's name.
    let from = if experiment.source.starts_with("built-in ") {
        experiment.name.clone()
    } else {
        std::fs::canonicalize(&experiment.source)
            .with_context(|| format!("could not find {}", experiment.source))?
            .display()
            .to_string()
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("artifacts/sweeps").join(&experiment.name));
    let dir = std::path::absolute(&out)
        .with_context(|| format!("could not make {} absolute", out.display()))?;
    let program = std::env::current_exe().context("could not find this program's path")?;
    let workdir = std::env::current_dir().context("could not read the working directory")?;
    let mut sweep = Sweep::expand(SweepSpec {
        experiment: &experiment,
        from,
        agents: &args.agents,
        seeds: &seeds,
        episodes: args.episodes,
        max_minutes: args.max_minutes,
        dir,
        program,
        workdir,
    })?;
    let mode = match (args.resume, args.force) {
        (true, _) => StartMode::Resume,
        (_, true) => StartMode::Force,
        _ => StartMode::New,
    };
    // One sweep at a time in a directory: from reading its manifest to writing it, and while
    // its runs train here (a dry run writes nothing, not even the lock).
    let _lock = match args.dry_run {
        true => None,
        false => Some(RunLock::acquire_sweep(&sweep.dir)?),
    };
    if args.slurm {
        slurm(&args, sweep, mode, &options)
    } else {
        let todo = sweep.prepare(mode)?;
        if mode == StartMode::Force {
            sweep.clear_runs()?;
        }
        sweep.write()?;
        local(&args, &sweep, &todo)
    }
}

/// Runs the sweep here, `--jobs` runs at a time.
fn local(args: &Args, sweep: &Sweep, todo: &[usize]) -> Result<()> {
    if todo.is_empty() {
        eprintln!(
            "sweep {}: all {} runs are done ({})",
            sweep.experiment,
            sweep.runs.len(),
            sweep.dir.display()
        );
        return Ok(());
    }
    let jobs = args
        .jobs
        .unwrap_or_else(|| (cores() / sweep.threads()).max(1));
    let signals = sweep_signals()?;
    let live = std::io::stderr().is_terminal();
    let report = run_local(sweep, todo, jobs, live, signals)?;
    let failed: Vec<String> = report
        .outcomes
        .iter()
        .filter(|(_, o)| matches!(o, Outcome::Failed(_)))
        .map(|(i, _)| sweep.runs[*i].name())
        .collect();
    let unfinished =
        report.count(|o| matches!(o, Outcome::Stopped | Outcome::Quit | Outcome::NotStarted));
    if report.quit {
        eprintln!(
            "quit at once on a second Ctrl-C; continue with {}",
            resume_command(args, sweep)
        );
        std::process::exit(130);
    }
    if !failed.is_empty() {
        bail!(
            "{} of {} runs failed: {} (each run's output is in its train.log); fix the cause and \
             continue with {}",
            failed.len(),
            sweep.runs.len(),
            failed.join(", "),
            resume_command(args, sweep)
        );
    }
    if unfinished > 0 {
        // The minutes are each run's in all: one that trained all of them stops again at once.
        let minutes = match args.max_minutes {
            Some(m) => {
                format!(" (a run that trained its {m} minutes needs a larger --max-minutes)")
            }
            None => String::new(),
        };
        eprintln!(
            "{unfinished} run(s) unfinished, each with a checkpoint: continue with {}{minutes}",
            resume_command(args, sweep)
        );
    }
    Ok(())
}

/// Writes the batch script and submits it (or prints it, with --dry-run).
fn slurm(args: &Args, mut sweep: Sweep, mode: StartMode, options: &SlurmOptions) -> Result<()> {
    let todo = sweep.prepare(mode)?;
    if todo.is_empty() {
        eprintln!(
            "sweep {}: all {} runs are done; nothing to submit",
            sweep.experiment,
            sweep.runs.len()
        );
        return Ok(());
    }
    let script = slurm_script(&sweep, &todo, options)?;
    let path = sweep.dir.join(SCRIPT_FILE);
    if args.dry_run {
        print!("{script}");
        eprintln!(
            "dry run: nothing written or submitted; without --dry-run this script goes to {} \
             and is submitted with sbatch ({} task(s))",
            path.display(),
            todo.len()
        );
        return Ok(());
    }
    // Everything is checked (the paths, the script, sbatch here): only now is --force's
    // deletion done.
    if !sbatch_found() {
        return Err(SweepError::NoSbatch.into());
    }
    if mode == StartMode::Force {
        sweep.clear_runs()?;
    }
    let output = sweep.dir.join(SLURM_OUTPUT_DIR);
    std::fs::create_dir_all(&output)
        .with_context(|| format!("could not create {}", output.display()))?;
    sweep.write()?;
    pixel_perfect::files::write_atomically(&path, script.as_bytes())?;
    let id = submit(&path)?;
    sweep.slurm_jobs.push(SlurmJob {
        id: id.clone(),
        array: pixel_perfect::sweep::array_spec(&todo),
        runs: sweep.runs.iter().map(|r| r.name()).collect(),
    });
    sweep.write()?;
    println!("{id}");
    eprintln!(
        "submitted {} as Slurm job {id}: {} task(s), one per run, into {}; see them with \
         `pixel-perfect status {}`",
        path.display(),
        todo.len(),
        sweep.dir.display(),
        sweep.dir.display()
    );
    Ok(())
}

/// The command that continues this sweep.
fn resume_command(args: &Args, sweep: &Sweep) -> String {
    let mut parts = vec![
        "pixel-perfect sweep".to_string(),
        args.experiment.clone(),
        format!("--seeds {}", args.seeds),
    ];
    if !args.agents.is_empty() {
        parts.push(format!("--agents {}", args.agents.join(",")));
    }
    if let Some(n) = args.episodes {
        parts.push(format!("--episodes {n}"));
    }
    if let Some(m) = args.max_minutes {
        parts.push(format!("--max-minutes {m}"));
    }
    parts.push(format!("--out {}", sweep.dir.display()));
    if let Some(j) = args.jobs {
        parts.push(format!("--jobs {j}"));
    }
    if args.slurm {
        parts.push("--slurm".into());
    }
    if let Some(p) = &args.partition {
        parts.push(format!("--partition {p}"));
    }
    if let Some(t) = &args.time {
        parts.push(format!("--time {t}"));
    }
    parts.push("--resume".into());
    parts.join(" ")
}
