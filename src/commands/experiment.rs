//! `experiment NAME`: train the agents of an experiment file at once, a thread each.

use std::path::{Path, PathBuf};

use anyhow::Result;
use pixel_perfect::backend;
use pixel_perfect::config::Settings;
use pixel_perfect::experiment;
use pixel_perfect::run::{train_all, AgentRun};

use super::{experiments_dir, StartFlags};

#[derive(clap::Args)]
pub struct Args {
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
}

pub fn run(args: Args) -> Result<()> {
    let experiment = experiment::load(&args.name, experiments_dir())?;
    let overrides = Settings {
        episodes: args.episodes,
        seed: args.seed,
        ..Settings::default()
    };
    let out = args
        .out
        .unwrap_or_else(|| Path::new("artifacts").join(&experiment.name));
    let runs: Vec<AgentRun> = experiment
        .configs(&args.agents, &overrides)?
        .into_iter()
        .map(|(name, config)| AgentRun {
            out: out.join(&name),
            name,
            config,
        })
        .collect();
    let stop = args.start.arm()?;
    eprintln!(
        "{}: {} agent(s) on {} into {}",
        experiment.name,
        runs.len(),
        backend::NAME,
        out.display()
    );
    train_all(&runs, args.start.mode(), &stop)?;
    Ok(())
}
