//! The `pixel-perfect` command line.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use model::Policy;
use pixel_perfect::backend::{self, Compute};
use pixel_perfect::config::{Baseline, ObservationKind, OptimizerKind, TrainingConfig};
use pixel_perfect::eval::evaluate;
use pixel_perfect::experiment::{self, AgentSpec};
use pixel_perfect::reinforce::ActionChoice;
use pixel_perfect::run::{train_all, AgentRun};
use pixel_perfect::train::StartMode;

/// Train a neural network to play Atari Pong from pixels with the REINFORCE policy gradient,
/// reproducing "Pixel Perfect - Playing Atari Pong with Policy Gradient Reinforcement Learning".
#[derive(Parser)]
#[command(name = "pixel-perfect", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train the agents of an experiment (exp1, exp2, agent4, or a .toml file), a thread each.
    Experiment {
        /// Experiment name (a file in experiments/) or the path of an experiment file.
        name: String,
        /// Train only these agents (comma-separated names).
        #[arg(long, value_delimiter = ',')]
        agents: Vec<String>,
        /// Run directory; agents go in DIR/<agent> [default: artifacts/<experiment>].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Override the number of episodes of every agent (for a quick look).
        #[arg(long, value_name = "N")]
        episodes: Option<u64>,
        /// Override the seed of every agent.
        #[arg(long)]
        seed: Option<u64>,
        #[command(flatten)]
        start: StartFlags,
    },
    /// Train one agent from flags, or from an experiment file's agent with flags on top.
    Train(TrainArgs),
    /// Measure how often a trained agent wins whole games.
    Eval {
        /// A model record (.mpk) or a run directory holding model.mpk.
        #[arg(long, value_name = "PATH")]
        model: PathBuf,
        /// Games to play.
        #[arg(long, default_value_t = 100)]
        games: u64,
        /// Seed of the games (emulator and action sampling).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Take the most likely action instead of sampling from the policy.
        #[arg(long)]
        greedy: bool,
        /// Emulators to run at once [default: the number of cores].
        #[arg(long)]
        threads: Option<usize>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Regenerate the paper's results from runs: Table I, the curves, the weight images, the
    /// win rates, in report/report.md beside them.
    Report {
        /// An experiment name (its runs under artifacts/), a folder of runs, or a run directory.
        target: String,
        /// Games per agent for the win rate (evaluated once per model and saved).
        #[arg(long, default_value_t = 100)]
        games: u64,
        /// Seed of the evaluation games.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Evaluate again even where a saved evaluation of the current model exists.
        #[arg(long)]
        fresh_eval: bool,
    },
    /// Record a GIF of a trained agent playing.
    Record {
        /// A model record (.mpk) or a run directory holding model.mpk.
        #[arg(long, value_name = "PATH")]
        model: PathBuf,
        /// The GIF to write.
        #[arg(long, value_name = "FILE.gif")]
        out: PathBuf,
        /// Games to play.
        #[arg(long, default_value_t = 1)]
        games: u64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Take the most likely action instead of sampling.
        #[arg(long)]
        greedy: bool,
        /// Pixels per screen pixel.
        #[arg(long, default_value_t = 2)]
        scale: u16,
        /// Keep one step in N (a step is 4 frames): 2 halves the file.
        #[arg(long, default_value_t = 1)]
        stride: u32,
        /// Stop after this many steps in all.
        #[arg(long, default_value_t = 6000)]
        max_steps: u64,
    },
    /// List the experiments available.
    List,
    /// Measure where training time goes: emulator, preprocessing, forward, update, training
    /// frames/s of one and two agents, eval; each beside the raw emulator.
    Bench {
        /// Seconds per measurement (at least 1).
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Args)]
struct StartFlags {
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
}

#[derive(Args)]
#[command(allow_negative_numbers = true)]
struct TrainArgs {
    /// Start from this agent of an experiment file (name or path); needs --agent if it has several.
    #[arg(long, value_name = "EXPERIMENT")]
    from: Option<String>,
    /// The agent of --from to take.
    #[arg(long, requires = "from")]
    agent: Option<String>,
    /// Run directory [default: artifacts/train/<agent>].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    #[arg(long)]
    episodes: Option<u64>,
    #[arg(long)]
    gamma: Option<f64>,
    #[arg(long)]
    learning_rate: Option<f64>,
    #[arg(long)]
    hidden_size: Option<usize>,
    /// Steps after which an episode is cut off (0: whole games).
    #[arg(long)]
    max_steps: Option<u64>,
    #[arg(long, value_enum)]
    baseline: Option<BaselineArg>,
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Trajectories per update, sampled on as many emulators and threads.
    #[arg(long, value_name = "N")]
    trajectories_per_update: Option<usize>,
    /// What the policy sees: the frame (the paper) or the difference of frames.
    #[arg(long, value_enum)]
    observation: Option<ObservationArg>,
    /// Normalise each update's advantages to zero mean and unit variance.
    #[arg(long)]
    normalize_advantages: bool,
    /// Restart the reward-to-go at each point scored.
    #[arg(long)]
    restart_return_at_point: bool,
    #[arg(long, value_enum)]
    optimizer: Option<OptimizerArg>,
    /// Clip the gradient to this L2 norm.
    #[arg(long, value_name = "NORM")]
    max_grad_norm: Option<f64>,
    /// Evaluate every N episodes (a few games, greedy and sampled) into evaluations.csv.
    #[arg(long, value_name = "N")]
    eval_every: Option<u64>,
    /// Games of each such evaluation.
    #[arg(long, value_name = "N")]
    eval_games: Option<u64>,
    #[command(flatten)]
    start: StartFlags,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ObservationArg {
    Frame,
    Difference,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum OptimizerArg {
    Adam,
    Rmsprop,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum BaselineArg {
    None,
    Mean,
}

fn main() {
    let cli = Cli::parse();
    if let Err(err) = run(cli) {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}

/// Ctrl-C asks the training loops to stop after the current episode and write a checkpoint;
/// a second Ctrl-C exits at once.
static STOP: AtomicBool = AtomicBool::new(false);

/// Sets the stop flag after `minutes`, so that runs can be sized to the time a user has.
fn stop_after(minutes: Option<f64>) -> Result<()> {
    let Some(minutes) = minutes else {
        return Ok(());
    };
    if !(minutes > 0.0 && minutes.is_finite()) {
        bail!("--max-minutes must be a positive number of minutes");
    }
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
    Ok(())
}

fn install_stop_handler() -> Result<()> {
    ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\nstopping after the current episode (Ctrl-C again to quit at once)");
    })
    .context("could not install the Ctrl-C handler")
}

fn run(cli: Cli) -> Result<()> {
    let experiments_dir = Path::new("experiments");
    match cli.command {
        Command::Experiment {
            name,
            agents,
            out,
            episodes,
            seed,
            start,
        } => {
            let experiment = experiment::load(&name, experiments_dir)?;
            for wanted in &agents {
                if !experiment.agents.iter().any(|(n, _)| n == wanted) {
                    bail!(
                        "{} has no agent '{wanted}'; its agents: {}",
                        experiment.source,
                        experiment
                            .agents
                            .iter()
                            .map(|(n, _)| n.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    );
                }
            }
            let out = out.unwrap_or_else(|| Path::new("artifacts").join(&experiment.name));
            let mut runs = Vec::new();
            for (agent, mut config) in experiment.agents {
                if !agents.is_empty() && !agents.contains(&agent) {
                    continue;
                }
                if let Some(n) = episodes {
                    config.episodes = n;
                }
                if let Some(s) = seed {
                    config.seed = s;
                }
                let problems = config.problems();
                if !problems.is_empty() {
                    bail!("agent {agent}: {}", problems.join("; "));
                }
                runs.push(AgentRun {
                    out: out.join(&agent),
                    name: agent,
                    config,
                });
            }
            install_stop_handler()?;
            stop_after(start.max_minutes)?;
            eprintln!(
                "{}: {} agent(s) on {} into {}",
                experiment.name,
                runs.len(),
                backend::NAME,
                out.display()
            );
            train_all(&runs, start.mode(), &STOP)?;
            Ok(())
        }
        Command::Train(args) => {
            let (name, config) = train_config(&args, experiments_dir)?;
            let out = args
                .out
                .clone()
                .unwrap_or_else(|| Path::new("artifacts/train").join(&name));
            install_stop_handler()?;
            stop_after(args.start.max_minutes)?;
            train_all(&[AgentRun { name, config, out }], args.start.mode(), &STOP)?;
            Ok(())
        }
        Command::Eval {
            model,
            games,
            seed,
            greedy,
            threads,
            json,
        } => {
            if games == 0 {
                bail!("--games must be at least 1");
            }
            let policy = Policy::<Compute>::load(&model, &backend::device())?;
            let threads = threads
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let choice = if greedy {
                ActionChoice::Greedy
            } else {
                ActionChoice::Sample
            };
            let result = evaluate(&policy.snapshot(), games, seed, choice, threads)?;
            if json {
                println!("{}", serde_json::to_string(&result)?);
            } else {
                println!("model          {}", model.display());
                println!("games          {}", result.games);
                println!("wins           {}", result.wins);
                println!("losses         {}", result.losses);
                println!(
                    "win rate       {:.1}% (95% CI {:.1}%-{:.1}%)",
                    100.0 * result.win_rate,
                    100.0 * result.win_rate_low,
                    100.0 * result.win_rate_high
                );
                println!(
                    "mean points    {:.2} for, {:.2} against",
                    result.mean_points_for, result.mean_points_against
                );
            }
            Ok(())
        }
        Command::Bench { seconds, json } => {
            if !(seconds >= 1.0 && seconds.is_finite()) {
                bail!("--seconds must be a number of seconds, at least 1 (each training figure needs whole episodes)");
            }
            let report = pixel_perfect::bench::run::<backend::Training>(
                seconds,
                backend::NAME,
                &backend::device(),
            )?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                pixel_perfect::bench::print(&report);
            }
            Ok(())
        }
        Command::Report {
            target,
            games,
            seed,
            fresh_eval,
        } => {
            if games == 0 {
                bail!("--games must be at least 1");
            }
            let options = pixel_perfect::report::ReportOptions {
                games,
                seed,
                threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
                fresh_eval,
            };
            let out = pixel_perfect::report::write_report(&target, &options)?;
            println!("report written to {}", out.join("report.md").display());
            Ok(())
        }
        Command::Record {
            model,
            out,
            games,
            seed,
            greedy,
            scale,
            stride,
            max_steps,
        } => {
            if games == 0 || scale == 0 || stride == 0 || max_steps == 0 {
                bail!("--games, --scale, --stride and --max-steps must be at least 1");
            }
            if scale > 8 {
                bail!("--scale must be at most 8");
            }
            if out.extension().is_none_or(|e| e != "gif") {
                bail!("--out must name a .gif file (got {})", out.display());
            }
            let policy = Policy::<Compute>::load(&model, &backend::device())?;
            let options = pixel_perfect::record::RecordOptions {
                games,
                seed,
                choice: if greedy {
                    ActionChoice::Greedy
                } else {
                    ActionChoice::Sample
                },
                scale,
                stride,
                max_steps,
            };
            let r = pixel_perfect::record::record(&policy.snapshot(), &out, &options)?;
            println!(
                "{}: {} frames of {} x {}, {:.1} MB",
                out.display(),
                r.frames,
                r.width,
                r.height,
                r.bytes as f64 / 1e6
            );
            Ok(())
        }
        Command::List => {
            for name in experiment::available(experiments_dir) {
                let e = experiment::load(&name, experiments_dir)?;
                println!("{name:10} {}", e.description);
            }
            Ok(())
        }
    }
}

/// The agent `train` runs: --from's agent (or the paper's defaults), with the flags on top.
fn train_config(args: &TrainArgs, experiments_dir: &Path) -> Result<(String, TrainingConfig)> {
    let (name, mut config) = match &args.from {
        Some(source) => {
            let experiment = experiment::load(source, experiments_dir)?;
            let names: Vec<&str> = experiment.agents.iter().map(|(n, _)| n.as_str()).collect();
            let found = match &args.agent {
                Some(wanted) => experiment.agents.iter().find(|(n, _)| n == wanted),
                None if experiment.agents.len() == 1 => experiment.agents.first(),
                None => bail!(
                    "{} has several agents ({}): choose one with --agent",
                    experiment.source,
                    names.join(", ")
                ),
            };
            found.cloned().with_context(|| {
                format!(
                    "{} has no such agent; its agents: {}",
                    experiment.source,
                    names.join(", ")
                )
            })?
        }
        None => ("agent".to_string(), AgentSpec::default_config()),
    };
    if let Some(v) = args.episodes {
        config.episodes = v;
    }
    if let Some(v) = args.gamma {
        config.gamma = v;
    }
    if let Some(v) = args.learning_rate {
        config.learning_rate = v;
    }
    if let Some(v) = args.hidden_size {
        config.hidden_size = v;
    }
    if let Some(v) = args.max_steps {
        config.max_steps = (v > 0).then_some(v);
    }
    if let Some(v) = args.baseline {
        config.baseline = match v {
            BaselineArg::None => Baseline::None,
            BaselineArg::Mean => Baseline::Mean,
        };
    }
    if let Some(v) = args.seed {
        config.seed = v;
    }
    if let Some(v) = args.checkpoint_every {
        config.checkpoint_every = v;
    }
    if let Some(v) = args.trajectories_per_update {
        config.trajectories_per_update = v;
    }
    if let Some(v) = args.observation {
        config.observation = match v {
            ObservationArg::Frame => ObservationKind::Frame,
            ObservationArg::Difference => ObservationKind::Difference,
        };
    }
    if let Some(v) = args.optimizer {
        config.optimizer = match v {
            OptimizerArg::Adam => OptimizerKind::Adam,
            OptimizerArg::Rmsprop => OptimizerKind::Rmsprop,
        };
    }
    config.normalize_advantages |= args.normalize_advantages;
    config.restart_return_at_point |= args.restart_return_at_point;
    if args.max_grad_norm.is_some() {
        config.max_grad_norm = args.max_grad_norm;
    }
    if args.eval_every.is_some() {
        config.eval_every = args.eval_every;
    }
    if let Some(v) = args.eval_games {
        config.eval_games = v;
    }
    let problems = config.problems();
    if !problems.is_empty() {
        bail!("invalid hyperparameters:\n  {}", problems.join("\n  "));
    }
    Ok((name, config))
}
