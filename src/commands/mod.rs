//! One module per command: its flags, checked once, and what it runs.

pub mod bench;
pub mod eval;
pub mod experiment;
pub mod list;
pub mod record;
pub mod report;
pub mod train;

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{bail, Context, Result};
use pixel_perfect::config::MAX_FRAMESKIP;
use pixel_perfect::eval::GameRules;
use pixel_perfect::rollout::ActionChoice;
use pixel_perfect::run_dir::StartMode;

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
    /// Stop cleanly (checkpoint written) after this many minutes; continue with --resume.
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

    /// Checks `--max-minutes`, then arms the stop flag: on Ctrl-C and after the minutes.
    fn arm(&self) -> Result<&'static AtomicBool> {
        if let Some(minutes) = self.max_minutes {
            if !(minutes > 0.0 && minutes.is_finite()) {
                bail!("--max-minutes must be a positive number of minutes");
            }
        }
        install_stop_handler()?;
        stop_after(self.max_minutes);
        Ok(&STOP)
    }
}

/// Ctrl-C asks the training loops to stop after the current update and write a checkpoint;
/// a second Ctrl-C exits at once.
static STOP: AtomicBool = AtomicBool::new(false);

/// Sets the stop flag after `minutes`, so that runs can be sized to the time a user has.
fn stop_after(minutes: Option<f64>) {
    let Some(minutes) = minutes else {
        return;
    };
    std::thread::spawn(move || {
        std::thread::sleep(std::time::Duration::from_secs_f64(minutes * 60.0));
        if !STOP.swap(true, Ordering::SeqCst) {
            let span = if minutes == 1.0 {
                "1 minute is".to_string()
            } else {
                format!("{minutes} minutes are")
            };
            eprintln!("\n{span} up: stopping after the current update");
        }
    });
}

fn install_stop_handler() -> Result<()> {
    ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\nstopping after the current update (Ctrl-C again to quit at once)");
    })
    .context("could not install the Ctrl-C handler")
}

/// The rules of the games `eval` and `record` play: the flags', else those the model at
/// `model` was trained under, else Pong-v5's; with where they came from.
#[derive(clap::Args)]
pub struct RulesFlags {
    /// Emulator frames per step [default: the run's, from its config.json, else 4].
    #[arg(long, value_name = "N")]
    frameskip: Option<u32>,
    /// Probability that the emulator repeats the previous action on a frame [default: the
    /// run's, else 0.25].
    #[arg(long, value_name = "P")]
    sticky_action_probability: Option<f32>,
}

impl RulesFlags {
    fn rules(&self, model: &Path) -> Result<(GameRules, String)> {
        let (mut rules, mut source) = match GameRules::of_model(model)? {
            Some((rules, config)) => (rules, format!("the run's, {}", config.display())),
            None => (GameRules::default(), "Pong-v5's".to_string()),
        };
        if self.frameskip.is_some() || self.sticky_action_probability.is_some() {
            source = format!("flags, then {source}");
        }
        rules.frameskip = self.frameskip.unwrap_or(rules.frameskip);
        rules.sticky_action_probability = self
            .sticky_action_probability
            .unwrap_or(rules.sticky_action_probability);
        if !(1..=MAX_FRAMESKIP).contains(&rules.frameskip) {
            bail!("--frameskip must be within 1..={MAX_FRAMESKIP}");
        }
        if !(0.0..=1.0).contains(&rules.sticky_action_probability) {
            bail!("--sticky-action-probability must be within [0, 1]");
        }
        Ok((rules, source))
    }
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
