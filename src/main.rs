//! The `pixel-perfect` command line: parses the command and hands it to its module in
//! `commands/`.

mod commands;

use clap::{Parser, Subcommand};

use commands::{
    bench, eval, experiment, export, import, list, record, report, status, sweep, train,
};

/// Train a neural network to play Atari Pong from pixels with policy gradients (REINFORCE, A2C,
/// PPO), reproducing "Pixel Perfect - Playing Atari Pong with Policy Gradient Reinforcement
/// Learning" and going past it.
#[derive(Parser)]
#[command(name = "pixel-perfect", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// `train`'s flags hold every setting, which makes its variant the largest by far; the command
// is parsed once, so its size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Train the agents of an experiment (exp1, exp2, agent4, or a .toml file), a thread each.
    Experiment(experiment::Args),
    /// Train an experiment's agents over several seeds, each run its own `train`: here, a few
    /// at a time, or on Slurm as a job array (--slurm).
    Sweep(sweep::Args),
    /// Show where each run of a sweep (or of a folder of runs) stands.
    Status(status::Args),
    /// Train one agent from flags, or from an experiment file's agent with flags on top.
    Train(train::Args),
    /// Measure how often a trained agent wins whole games, and its mean score over them.
    Eval(eval::Args),
    /// Regenerate the paper's results from runs: Table I, the curves, the weight images, the
    /// win rates and scores, in report/report.md beside them.
    Report(report::Args),
    /// Record a GIF of a trained agent playing.
    Record(record::Args),
    /// Write a trained agent as a folder in the Hugging Face layout: model.safetensors under
    /// PyTorch's names, config.json, a model card and a replay.
    Export(export::Args),
    /// Read a PyTorch state dict (.safetensors or .pt) with its config.json as a run directory.
    Import(import::Args),
    /// List the experiments available.
    List,
    /// Measure where training time goes: emulator, preprocessing, forward, update, training
    /// frames/s of one and two agents, eval; each beside the raw emulator.
    Bench(bench::Args),
}

fn main() {
    end_quietly_on_a_closed_pipe();
    let command = Cli::parse().command;
    // Commands that train or run a policy start the backend's device first, so that a machine
    // it cannot run on gets an error rather than a panic.
    if !matches!(
        command,
        Command::List | Command::Status(_) | Command::Sweep(_)
    ) {
        if let Err(err) = pixel_perfect::backend::check() {
            eprintln!("error: {err}");
            std::process::exit(1);
        }
    }
    let result = match command {
        Command::Experiment(args) => experiment::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Status(args) => status::run(args),
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Report(args) => report::run(args),
        Command::Record(args) => record::run(args),
        Command::Export(args) => export::run(args),
        Command::Import(args) => import::run(args),
        Command::List => list::run(),
        Command::Bench(args) => bench::run(args),
    };
    if let Err(err) = result {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}

/// A closed pipe (`pixel-perfect status DIR | head -1`) ends the program quietly, as it ends
/// Unix tools, where Rust's default (the signal ignored) makes the next print panic.
fn end_quietly_on_a_closed_pipe() {
    #[cfg(unix)]
    // SAFETY: done first, before any thread starts; the default action runs no handler.
    unsafe {
        use nix::sys::signal::{signal, SigHandler, Signal};
        let _ = signal(Signal::SIGPIPE, SigHandler::SigDfl);
    }
}
