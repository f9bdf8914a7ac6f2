//! `train`: one agent from flags, or from an experiment file's agent with flags on top.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Result};
use pixel_perfect::config::{self, Settings, TrainingConfig};
use pixel_perfect::experiment;
use pixel_perfect::run::{train_all, AgentRun};
use pixel_perfect::sweep::{self, Requeue};

use super::{experiments_dir, terminated, StartFlags};

#[derive(clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// Start from this agent of an experiment file (name or path); needs --agent if it has several.
    #[arg(long, value_name = "EXPERIMENT")]
    from: Option<String>,
    /// The agent of --from to take.
    #[arg(long, requires = "from")]
    agent: Option<String>,
    /// Run directory [default: artifacts/train/<agent>].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    #[command(flatten)]
    settings: Settings,
    #[command(flatten)]
    start: StartFlags,
}

pub fn run(args: Args) -> Result<()> {
    let (name, config) = agent_config(&args)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("artifacts/train").join(&name));
    let stop = args.start.arm()?;
    let summaries = train_all(&[AgentRun { name, config, out }], args.start.mode(), &stop)?;
    if terminated() && summaries.iter().any(|s| s.stopped) {
        requeue_at_time_limit()?;
    }
    Ok(())
}

/// Inside a Slurm task stopped by its time limit's SIGTERM, puts the task back in the queue
/// (see [`pixel_perfect::sweep::requeue_at_time_limit`]) and says so.
fn requeue_at_time_limit() -> Result<()> {
    match sweep::requeue_at_time_limit()? {
        Requeue::Requeued { job, left } => eprintln!(
            "Slurm job {job} has {left} s left of its time limit: requeued, it resumes from \
             this checkpoint"
        ),
        Requeue::NotTimeLimit { state, left } => {
            let left = left.map_or_else(|| "no time limit".to_string(), |s| format!("{s} s left"));
            eprintln!(
                "this Slurm task's SIGTERM is not its time limit's ({state}, {left}): the \
                 program does not requeue it (a cluster that requeues preempted jobs does; \
                 else continue with `sweep ... --resume`)"
            )
        }
        Requeue::NotSlurm => {}
    }
    Ok(())
}

/// The agent to train: --from's agent (or the paper's defaults), with the flags on top.
fn agent_config(args: &Args) -> Result<(String, TrainingConfig)> {
    let Some(source) = &args.from else {
        let config = config::resolve(&[&args.settings])
            .map_err(|problems| anyhow!("invalid hyperparameters:\n  {problems}"))?;
        return Ok(("agent".to_string(), config));
    };
    let experiment = experiment::load(source, experiments_dir())?;
    let names = experiment.agent_names();
    let name = match &args.agent {
        Some(wanted) if names.contains(&wanted.as_str()) => wanted.clone(),
        Some(_) => bail!(
            "{} has no such agent; its agents: {}",
            experiment.source,
            names.join(", ")
        ),
        None if names.len() == 1 => names[0].to_string(),
        None => bail!(
            "{} has several agents ({}): choose one with --agent",
            experiment.source,
            names.join(", ")
        ),
    };
    let mut configs = experiment.configs(std::slice::from_ref(&name), &args.settings)?;
    Ok(configs.remove(0))
}
