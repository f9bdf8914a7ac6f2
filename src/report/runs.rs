//! Run discovery: the runs a report is made of, and what it reads of each. A target is a run,
//! a folder of runs, a sweep (a folder of agents, each a folder of runs `seed-<S>/`), or a
//! folder of sweeps, reported as one.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::metrics::{read_metrics, read_rows, EpisodeRecord, EvaluationRecord};
use crate::run_dir::{EVALUATIONS_FILE, METRICS_FILE};

/// One agent's run, as the report reads it.
pub(super) struct AgentRun {
    pub name: String,
    pub dir: PathBuf,
    pub metrics: Vec<EpisodeRecord>,
    /// Evaluations made during training (empty if the run made none).
    pub evaluations: Vec<EvaluationRecord>,
}

/// One agent of a sweep: its runs, one per seed, in the order of the seeds.
pub(super) struct SweepAgent {
    pub name: String,
    pub seeds: Vec<(u64, AgentRun)>,
}

/// What a report is made of.
pub(super) enum Found {
    /// A run or a folder of runs, as `find_runs` reads them.
    Runs(PathBuf, Vec<AgentRun>),
    /// A sweep: its folder, its agents in the order of their names, and the seed folders left
    /// out because they have no complete episode yet.
    Sweep(PathBuf, Vec<SweepAgent>, Vec<PathBuf>),
    /// A model without training logs: an imported run, or an exported folder.
    Model(AgentRun),
}

/// What `target` (as `find_runs` takes it) holds: a sweep if one of its folders holds runs
/// named `seed-<S>` (or, one level further down, if its folders are sweeps: their agents as
/// one sweep), else runs.
pub(super) fn find(target: &str) -> Result<Found> {
    let root = resolve_root(target)?;
    if root.join(METRICS_FILE).is_file() {
        return find_runs(target).map(|(root, runs)| Found::Runs(root, runs));
    }
    let model_only =
        root.join("model.mpk").is_file() || crate::export::portable_files(&root, None).is_some();
    if model_only {
        return Ok(Found::Model(AgentRun {
            name: folder_name(&root),
            dir: root,
            metrics: Vec::new(),
            evaluations: Vec::new(),
        }));
    }
    let (mut agents, mut left_out) = sweep_agents(&root)?;
    if agents.is_empty() && left_out.is_empty() {
        // A folder of sweeps (`results/` with `exp1/` and `exp2/`): their agents together.
        for sweep in sorted_folders(&root)? {
            let (found, not_started) = sweep_agents(&sweep)?;
            agents.extend(found);
            left_out.extend(not_started);
        }
        name_apart(&mut agents);
    }
    let agents: Vec<SweepAgent> = agents.into_iter().map(|(_, a)| a).collect();
    if agents.is_empty() && left_out.is_empty() {
        return find_runs(target).map(|(root, runs)| Found::Runs(root, runs));
    }
    if agents.is_empty() {
        bail!(
            "the sweep in {} has no run with a complete episode yet",
            root.display()
        );
    }
    Ok(Found::Sweep(root, agents, left_out))
}

/// The agents of the sweep in `root` (each with its sweep's folder name, for [`name_apart`])
/// and the seed folders without a complete episode.
#[allow(clippy::type_complexity)]
fn sweep_agents(root: &Path) -> Result<(Vec<(String, SweepAgent)>, Vec<PathBuf>)> {
    let mut agents = Vec::new();
    let mut left_out = Vec::new();
    for dir in sorted_folders(root)? {
        let seeds = seed_runs(&dir)?;
        if seeds.is_empty() {
            continue;
        }
        let name = folder_name(&dir);
        let mut runs = Vec::new();
        for (seed, seed_dir) in seeds {
            match read_started_run(seed_dir.clone())? {
                Some(mut run) => {
                    run.name = format!("{name}/{}", run.name);
                    runs.push((seed, run));
                }
                None => left_out.push(seed_dir),
            }
        }
        if !runs.is_empty() {
            agents.push((folder_name(root), SweepAgent { name, seeds: runs }));
        }
    }
    Ok((agents, left_out))
}

/// An agent's name that two sweeps share becomes `<sweep>/<agent>` in each, so that neither
/// is taken for the other (nor for the paper's agent of that name).
fn name_apart(agents: &mut [(String, SweepAgent)]) {
    let names: Vec<String> = agents.iter().map(|(_, a)| a.name.clone()).collect();
    for (sweep, agent) in agents.iter_mut() {
        if names.iter().filter(|n| **n == agent.name).count() > 1 {
            let qualified = format!("{sweep}/{}", agent.name);
            for (_, run) in &mut agent.seeds {
                run.name = format!("{sweep}/{}", run.name);
            }
            agent.name = qualified;
        }
    }
}

/// The folders in `root`, in the order of their names.
fn sorted_folders(root: &Path) -> Result<Vec<PathBuf>> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .with_context(|| format!("could not read {}", root.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    Ok(dirs)
}

/// The runs `seed-<S>/` (folders holding a metrics file) in `agent_dir`, in the order of `S`.
fn seed_runs(agent_dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let mut seeds: Vec<(u64, PathBuf)> = sorted_folders(agent_dir)?
        .into_iter()
        .filter(|p| p.join(METRICS_FILE).is_file())
        .filter_map(|p| {
            let seed = folder_name(&p).strip_prefix("seed-")?.parse().ok()?;
            Some((seed, p))
        })
        .collect();
    seeds.sort_by_key(|(seed, _)| *seed);
    Ok(seeds)
}

fn folder_name(dir: &Path) -> String {
    dir.file_name()
        .map_or("run".into(), |n| n.to_string_lossy().into_owned())
}

/// The runs under `target`: an experiment name (`artifacts/NAME`), a folder of runs, or a run.
/// Returns the folder they were found in and the runs, in the order of their folders' names.
fn find_runs(target: &str) -> Result<(PathBuf, Vec<AgentRun>)> {
    let root = resolve_root(target)?;
    let mut dirs: Vec<PathBuf> = if root.join(METRICS_FILE).is_file() {
        vec![root.clone()]
    } else {
        std::fs::read_dir(&root)
            .with_context(|| format!("could not read {}", root.display()))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.join(METRICS_FILE).is_file())
            .collect()
    };
    dirs.sort();
    if dirs.is_empty() {
        bail!(
            "{} holds no run (no {METRICS_FILE} in it or its folders)",
            root.display()
        );
    }
    let runs = dirs.into_iter().map(read_run).collect::<Result<_>>()?;
    Ok((root, runs))
}

/// `target` as a folder: itself if it is one, else `artifacts/target`.
fn resolve_root(target: &str) -> Result<PathBuf> {
    let path = PathBuf::from(target);
    if path.is_dir() {
        return Ok(path);
    }
    let under = Path::new("artifacts").join(target);
    if under.is_dir() {
        return Ok(under);
    }
    // A name (not a path) may be an experiment's, under artifacts/.
    let tried = if path.components().count() == 1 && !path.is_absolute() {
        format!("'{target}' or {}", under.display())
    } else {
        format!("'{target}'")
    };
    bail!(
        "no runs at {tried}: give an experiment name that has been trained, a folder of runs, \
         or a run directory"
    )
}

/// The metrics and evaluations of the run in `dir`, which must have a complete episode.
fn read_run(dir: PathBuf) -> Result<AgentRun> {
    let path = dir.join(METRICS_FILE);
    read_started_run(dir)?
        .with_context(|| format!("{} has no complete episode yet", path.display()))
}

/// The metrics and evaluations of the run in `dir`, or None if it has no complete episode.
fn read_started_run(dir: PathBuf) -> Result<Option<AgentRun>> {
    let metrics = read_metrics(&dir.join(METRICS_FILE))?;
    if metrics.is_empty() {
        return Ok(None);
    }
    let name = folder_name(&dir);
    let evaluations_path = dir.join(EVALUATIONS_FILE);
    let evaluations = if evaluations_path.is_file() {
        read_rows(&evaluations_path)?
    } else {
        Vec::new()
    };
    Ok(Some(AgentRun {
        name,
        dir,
        metrics,
        evaluations,
    }))
}
