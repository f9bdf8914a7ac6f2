//! Run discovery: the runs a report is made of, and what it reads of each.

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

/// The runs under `target`: an experiment name (`artifacts/NAME`), a folder of runs, or a run.
/// Returns the folder they were found in and the runs, in the order of their folders' names.
pub(super) fn find_runs(target: &str) -> Result<(PathBuf, Vec<AgentRun>)> {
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
    if !under.is_dir() {
        bail!(
            "no runs at '{target}' or {}: give an experiment name that has been trained, \
             a folder of runs, or a run directory",
            under.display()
        );
    }
    Ok(under)
}

/// The metrics and evaluations of the run in `dir`, which must have a complete episode.
fn read_run(dir: PathBuf) -> Result<AgentRun> {
    let metrics = read_metrics(&dir.join(METRICS_FILE))?;
    if metrics.is_empty() {
        bail!(
            "{} has no complete episode yet",
            dir.join(METRICS_FILE).display()
        );
    }
    let name = dir
        .file_name()
        .map_or("run".into(), |n| n.to_string_lossy().into_owned());
    let evaluations_path = dir.join(EVALUATIONS_FILE);
    let evaluations = if evaluations_path.is_file() {
        read_rows(&evaluations_path)?
    } else {
        Vec::new()
    };
    Ok(AgentRun {
        name,
        dir,
        metrics,
        evaluations,
    })
}
