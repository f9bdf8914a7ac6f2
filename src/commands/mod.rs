//! One module per command: its flags, checked once, and what it runs.

pub mod bench;
pub mod eval;
pub mod experiment;
pub mod export;
pub mod import;
pub mod list;
pub mod record;
pub mod report;
pub mod status;
pub mod sweep;
pub mod train;

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::{bail, Context, Result};
use pixel_perfect::eval::rules_of_model;
use pixel_perfect::play::ActionChoice;
use pixel_perfect::run_dir::StartMode;
use pixel_perfect::train::StopAfter;
use pong_env::{GameRules, RulesOverride};

/// Where experiment names are looked up before the built-in ones.
const EXPERIMENTS_DIR: &str = "experiments";

fn experiments_dir() -> &'static Path {
    Path::new(EXPERIMENTS_DIR)
}

/// How `experiment` and `train` treat a run directory that already holds a run, and when they
/// stop.
#[derive(clap::Args)]
pub struct StartFlags {
    /// Continue the run in the output directory from its last checkpoint.
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Delete the run in the output directory and start over.
    #[arg(long)]
    force: bool,
    /// Stop cleanly (checkpoint written) once the run has trained this many minutes in all,
    /// its earlier processes counted; continue with --resume and a larger M.
    #[arg(long, value_name = "M")]
    max_minutes: Option<f64>,
}

impl StartFlags {
    fn mode(&self) -> StartMode {
        match (self.resume, self.force) {
            (true, _) => StartMode::Resume,
            (_, true) => StartMode::Force,
            _ => StartMode::New,
        }
    }

    /// Checks `--max-minutes`, then arms the stop: on Ctrl-C, on SIGTERM, and for each run
    /// once it has trained the minutes.
    fn arm(&self) -> Result<StopAfter<'static>> {
        check_minutes(self.max_minutes)?;
        install_stop_handler(SecondCtrlC::Exits)?;
        Ok(StopAfter::new(&STOP, self.max_minutes))
    }
}

/// Refuses a `--max-minutes` that is not a positive number.
fn check_minutes(minutes: Option<f64>) -> Result<()> {
    if let Some(minutes) = minutes {
        if !(minutes > 0.0 && minutes.is_finite()) {
            bail!("--max-minutes must be a positive number of minutes");
        }
    }
    Ok(())
}

/// Ctrl-C and SIGTERM ask the training loops to stop after the current update and write a
/// checkpoint. A second Ctrl-C exits at once; SIGTERM never does: Slurm sends it at
/// preemption, at a requeue and before the time limit, and follows it with SIGKILL only after
/// a grace period, which the checkpoint must be written within.
static STOP: AtomicBool = AtomicBool::new(false);
/// Ctrl-Cs (SIGINT) and SIGTERMs received, for `sweep` to pass on to its runs.
static CTRL_C: AtomicUsize = AtomicUsize::new(0);
static TERMINATE: AtomicUsize = AtomicUsize::new(0);

/// Whether this process has received SIGTERM.
fn terminated() -> bool {
    TERMINATE.load(Ordering::SeqCst) > 0
}

/// What a Ctrl-C after the first does.
#[derive(Clone, Copy, PartialEq, Eq)]
enum SecondCtrlC {
    /// Exit at once (a training process).
    Exits,
    /// Only count it (`sweep`, which passes it on to its runs and waits for them).
    Counts,
}

fn install_stop_handler(second: SecondCtrlC) -> Result<()> {
    ctrlc::set_handler(move || {
        CTRL_C.fetch_add(1, Ordering::SeqCst);
        let stopping = STOP.swap(true, Ordering::SeqCst);
        match second {
            SecondCtrlC::Exits if stopping => std::process::exit(130),
            SecondCtrlC::Exits => {
                eprintln!("\nstopping after the current update (Ctrl-C again to quit at once)")
            }
            SecondCtrlC::Counts => {}
        }
    })
    .context("could not install the Ctrl-C handler")?;
    install_termination_handler(second)
}

/// Arms the stop handlers for `sweep`, which passes every Ctrl-C and SIGTERM on to its runs
/// and waits for them.
fn sweep_signals() -> Result<pixel_perfect::sweep::Signals> {
    install_stop_handler(SecondCtrlC::Counts)?;
    Ok(pixel_perfect::sweep::Signals {
        ctrl_c: &CTRL_C,
        terminate: &TERMINATE,
    })
}

/// SIGTERM: the first sets the stop flag, later ones change nothing (SIGKILL quits at once).
#[cfg(unix)]
fn install_termination_handler(second: SecondCtrlC) -> Result<()> {
    use signal_hook::consts::SIGTERM;
    let mut signals = signal_hook::iterator::Signals::new([SIGTERM])
        .context("could not install the SIGTERM handler")?;
    std::thread::spawn(move || {
        for _ in signals.forever() {
            TERMINATE.fetch_add(1, Ordering::SeqCst);
            let stopping = STOP.swap(true, Ordering::SeqCst);
            if second == SecondCtrlC::Exits {
                if stopping {
                    eprintln!("\nSIGTERM again: still stopping after the current update");
                } else {
                    eprintln!(
                        "\nSIGTERM: stopping after the current update, checkpoint written; \
                         continue with --resume"
                    );
                }
            }
        }
    });
    Ok(())
}

#[cfg(not(unix))]
fn install_termination_handler(_: SecondCtrlC) -> Result<()> {
    Ok(())
}

/// The rules asked for by the flags (`--frameskip`, `--sticky-action-probability`,
/// `--noop-max`), checked.
fn checked(overrides: RulesOverride) -> Result<RulesOverride> {
    let problems: Vec<String> = overrides.problems().iter().map(|p| p.as_flag()).collect();
    if !problems.is_empty() {
        anyhow::bail!("{}", problems.join("; "));
    }
    Ok(overrides)
}

/// The rules of the games `eval` and `record` play with `model`: the flags', else those the
/// model was trained under, else Pong-v5's; with where they came from.
fn rules(overrides: RulesOverride, model: &Path) -> Result<(GameRules, String)> {
    let (rules, mut source) = match rules_of_model(model)? {
        Some((rules, config)) => (rules, format!("the run's, {}", config.display())),
        None => (GameRules::default(), "Pong-v5's".to_string()),
    };
    if !overrides.is_empty() {
        source = format!("flags, then {source}");
    }
    Ok((overrides.apply(rules), source))
}

/// `--greedy` or not.
fn action_choice(greedy: bool) -> ActionChoice {
    if greedy {
        ActionChoice::Greedy
    } else {
        ActionChoice::Sample
    }
}

/// The number of cores, the default number of threads.
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
