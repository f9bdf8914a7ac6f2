//! `report TARGET`: the paper's results regenerated from runs.

use anyhow::{bail, Result};
use pixel_perfect::report::{write_report, ReportOptions};
use pong_env::{Protocol, RulesOverride};

use super::{checked, cores};

#[derive(clap::Args)]
pub struct Args {
    /// An experiment name (its runs under artifacts/), a folder of runs, or a run directory.
    target: String,
    /// Games per agent for the win rate and score (evaluated once per model and saved).
    #[arg(long, default_value_t = 100)]
    games: u64,
    /// Seed of the evaluation games.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Evaluate again even where a saved evaluation of the current model exists.
    #[arg(long)]
    fresh_eval: bool,
    /// The rules of the evaluation games, in place of each run's own (the report then goes
    /// to a folder of its own, such as `report-sticky-0`).
    #[command(flatten)]
    rules: RulesOverride,
    /// Score every model under these protocols too, each over the same games, in a table of
    /// its own (and across a sweep's seeds: mean and IQM): v4 (PongNoFrameskip-v4), v5
    /// (ALE/Pong-v5), v5-noop, comma-separated.
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    protocols: Vec<Protocol>,
}

pub fn run(args: Args) -> Result<()> {
    if args.games == 0 {
        bail!("--games must be at least 1");
    }
    if !args.protocols.is_empty() && !args.rules.is_empty() {
        bail!(
            "--protocols scores each model under whole rule sets of its own, so it cannot be \
             given with --frameskip, --sticky-action-probability or --noop-max: give one or the \
             other (make a report per rule set asked for)"
        );
    }
    let mut protocols = Vec::new();
    for p in args.protocols {
        if !protocols.contains(&p) {
            protocols.push(p);
        }
    }
    let options = ReportOptions {
        protocols,
        games: args.games,
        seed: args.seed,
        threads: cores(),
        fresh_eval: args.fresh_eval,
        rules: checked(args.rules)?,
    };
    let out = write_report(&args.target, &options)?;
    println!("report written to {}", out.join("report.md").display());
    Ok(())
}
