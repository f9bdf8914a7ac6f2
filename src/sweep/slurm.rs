//! The Slurm executor: a job array with a task per run, submitted with sbatch.

use std::collections::HashMap;
use std::path::Path;
use std::process::{Command, Stdio};

use anyhow::{Context, Result};

use super::{
    SlurmTime, Sweep, SweepError, ATTEMPT_MARK, LOG_FILE, SIGNAL_LEAD_S, SLURM_OUTPUT_DIR,
};

/// How a sweep is submitted to Slurm.
#[derive(Debug, Clone, Default)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    pub time: Option<SlurmTime>,
    /// At most this many tasks at once (`--array=...%N`).
    pub throttle: Option<usize>,
}

/// Checks a `--partition`: it is written into the script.
pub fn check_partition(partition: &str) -> Result<(), SweepError> {
    let ok = !partition.is_empty()
        && partition.split(',').all(|p| {
            !p.is_empty()
                && p.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        });
    if ok {
        Ok(())
    } else {
        Err(SweepError::Partition(partition.to_string()))
    }
}

/// `0-3,5,7-9`: the indices as Slurm's `--array` gives them.
pub fn array_spec(indices: &[usize]) -> String {
    let mut sorted = indices.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < sorted.len() {
        let mut j = i;
        while j + 1 < sorted.len() && sorted[j + 1] == sorted[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            sorted[i].to_string()
        } else {
            format!("{}-{}", sorted[i], sorted[j])
        });
        i = j + 1;
    }
    parts.join(",")
}

/// The indices an `--array` spec names (as [`array_spec`] writes them).
pub fn array_indices(spec: &str) -> Vec<usize> {
    let spec = spec.split('%').next().unwrap_or("");
    let mut out = Vec::new();
    for part in spec.split(',') {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
                    out.extend(a..=b);
                }
            }
            None => out.extend(part.parse::<usize>().ok()),
        }
    }
    out
}

/// Quotes `s` for the shell, in single quotes.
pub(super) fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/-_.,:=+@".contains(c))
    {
        return s.to_string();
    }
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// A path for an `#SBATCH` line, which takes no quoting.
pub(super) fn sbatch_path(path: &Path) -> Result<String, SweepError> {
    let text = path.display().to_string();
    if text
        .chars()
        .any(|c| c.is_whitespace() || "\"'%$\\`#".contains(c))
    {
        return Err(SweepError::UnscriptablePath(text));
    }
    Ok(text)
}

/// `text` for a comment line of the script: a control character (a newline would end the
/// comment and start a command) is written as `?`.
fn comment_text(text: &str) -> String {
    text.chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

/// A name for an `#SBATCH` line, which takes no quoting: letters, digits, `.`, `_`, `-`, `+`.
fn sbatch_name<'a>(what: &'static str, name: &'a str) -> Result<&'a str, SweepError> {
    let plain = |c: char| c.is_ascii_alphanumeric() || "._-+".contains(c);
    if name.is_empty() || !name.chars().all(plain) {
        return Err(SweepError::UnscriptableName {
            what,
            name: name.escape_debug().to_string(),
        });
    }
    Ok(name)
}

/// The sbatch script of `sweep`: a job array whose tasks `tasks` (indices into its runs) each
/// run `train ... --resume` for their run, `exec`ed so that the SIGTERM of a preemption, a
/// requeue or the time limit reaches the training process itself.
pub fn slurm_script(sweep: &Sweep, tasks: &[usize], options: &SlurmOptions) -> Result<String> {
    let dir = sbatch_path(&sweep.dir)?;
    sbatch_path(&sweep.workdir)?;
    let mut array = array_spec(tasks);
    if let Some(n) = options.throttle {
        array.push_str(&format!("%{n}"));
    }
    sbatch_name("the experiment's name", &sweep.experiment)?;
    let mut s = sbatch_header(sweep, &array, options, &dir);
    s.push_str(&task_body(sweep, &dir));
    s.push_str(&format!(
        "exec {} >>\"$run/{LOG_FILE}\" 2>&1\n",
        task_command(&sweep.runs[0].command)
    ));
    Ok(s)
}

/// The script's comments and `#SBATCH` lines, with the shell's options.
fn sbatch_header(sweep: &Sweep, array: &str, options: &SlurmOptions, dir: &str) -> String {
    let mut s = String::new();
    let seeds = sweep
        .seeds
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(",");
    s.push_str("#!/bin/bash\n");
    s.push_str(&format!(
        "# Pixel Perfect sweep of {} ({}): agents {}, seeds {seeds}.\n",
        comment_text(&sweep.experiment),
        comment_text(&sweep.source),
        comment_text(&sweep.agents.join(","))
    ));
    s.push_str(
        "# A task per run (agent x seed), each `pixel-perfect train ... --resume` into its own run\n\
         # directory. Written by `pixel-perfect sweep --slurm`; `pixel-perfect status DIR` shows\n\
         # the runs and their tasks.\n",
    );
    s.push_str(&format!("#SBATCH --job-name=pp-{}\n", sweep.experiment));
    s.push_str(&format!("#SBATCH --array={array}\n"));
    s.push_str("#SBATCH --ntasks=1\n");
    s.push_str(&format!("#SBATCH --cpus-per-task={}\n", sweep.threads()));
    if let Some(partition) = &options.partition {
        s.push_str(&format!("#SBATCH --partition={partition}\n"));
    }
    if let Some(time) = options.time {
        s.push_str(&format!("#SBATCH --time={time}\n"));
    }
    s.push_str("#SBATCH --requeue\n");
    s.push_str(&format!("#SBATCH --signal=B:TERM@{SIGNAL_LEAD_S}\n"));
    s.push_str("#SBATCH --open-mode=append\n");
    s.push_str(&format!(
        "#SBATCH --output={dir}/{SLURM_OUTPUT_DIR}/%A_%a.out\n"
    ));
    s.push_str(
        "#\n\
         # A preemption, `scontrol requeue` and the time limit (--signal: SIGTERM that many\n\
         # seconds before it) send the batch shell SIGTERM. The shell is replaced by the program\n\
         # (exec), so the program gets it: it stops after its current update, writes a\n\
         # checkpoint and exits; a requeued task (--requeue) resumes from that checkpoint. At\n\
         # the time limit the program requeues its own task (scontrol requeue).\n\
         set -eu\n",
    );
    s
}

/// The task's run, from its index (`SLURM_ARRAY_TASK_ID`): its agent, seed and directory,
/// where the task then goes and what it marks in the run's log.
fn task_body(sweep: &Sweep, dir: &str) -> String {
    let mut s = String::new();
    s.push_str(
        "case \"${SLURM_ARRAY_TASK_ID:?submit this script with sbatch: it is a job array}\" in\n",
    );
    for (i, run) in sweep.runs.iter().enumerate() {
        s.push_str(&format!(
            "  {i}) agent={} seed={} ;;\n",
            shell_quote(&run.agent),
            run.seed
        ));
    }
    s.push_str(&format!(
        "  *) echo \"task $SLURM_ARRAY_TASK_ID: this sweep has tasks 0-{} only\" >&2; exit 2 ;;\n\
         esac\n",
        sweep.runs.len().saturating_sub(1)
    ));
    // The program requeues the task at its time limit only where this says it is a sweep's.
    s.push_str(&format!("export {}=1\n", super::TASK_MARK));
    s.push_str(&format!("run={}/\"$agent/seed-$seed\"\n", shell_quote(dir)));
    s.push_str("mkdir -p \"$run\"\n");
    s.push_str(&format!(
        "cd {}\n",
        shell_quote(&sweep.workdir.display().to_string())
    ));
    s.push_str(&format!(
        "echo \"{ATTEMPT_MARK}Slurm job ${{SLURM_ARRAY_JOB_ID:-?}}_$SLURM_ARRAY_TASK_ID (restart \
         ${{SLURM_RESTART_COUNT:-0}}) on $(hostname) at $(date): $agent seed $seed ==\" >>\"$run/{LOG_FILE}\"\n"
    ));
    s
}

/// The command of run 0 (`first`), quoted, with its agent, seed and directory made the task's.
fn task_command(first: &[String]) -> String {
    let mut args: Vec<String> = Vec::new();
    let mut k = 0;
    while k < first.len() {
        let arg = &first[k];
        let value = first.get(k + 1);
        match (arg.as_str(), value) {
            ("--agent", Some(_)) => args.extend(["--agent".into(), "\"$agent\"".into()]),
            ("--seed", Some(_)) => args.extend(["--seed".into(), "\"$seed\"".into()]),
            ("--out", Some(_)) => args.extend(["--out".into(), "\"$run\"".into()]),
            _ => {
                args.push(shell_quote(arg));
                k += 1;
                continue;
            }
        }
        k += 2;
    }
    args.join(" ")
}

/// Whether `sbatch` can be run here (checked before `--force` deletes anything).
pub fn sbatch_found() -> bool {
    !matches!(
        Command::new("sbatch").arg("--version").output(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound
    )
}

/// Submits the script at `script` with `sbatch`; returns the job id.
pub fn submit(script: &Path) -> Result<String> {
    let output = match Command::new("sbatch")
        .arg("--parsable")
        .arg(script)
        .output()
    {
        Ok(output) => output,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(SweepError::NoSbatch.into())
        }
        Err(e) => return Err(e).context("could not run sbatch"),
    };
    let stdout = String::from_utf8_lossy(&output.stdout);
    let id = stdout.trim().split(';').next().unwrap_or("").to_string();
    if !output.status.success() || id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        return Err(SweepError::Submit {
            script: script.display().to_string(),
            message: format!(
                "{} {}",
                String::from_utf8_lossy(&output.stderr).trim(),
                stdout.trim()
            )
            .trim()
            .to_string(),
        }
        .into());
    }
    Ok(id)
}

/// The Slurm state of each run of `sweep` (by index) in the latest job that has its task:
/// from `squeue` while the task is queued or running, else from `sacct` where accounting is
/// on. `None` when `squeue` is not installed or the sweep was never submitted.
pub fn slurm_states(sweep: &Sweep) -> Option<HashMap<usize, String>> {
    let by_task = task_states(sweep, true)?;
    Some(run_states(sweep, &by_task))
}

/// The runs (`agent/seed-S`, `JOB_TASK STATE`) that a task of any of the sweep's jobs still
/// trains or will train (any state `squeue` lists: pending, running, requeued, completing,
/// ...), each task found through its own job's map, whatever runs the sweep lists now. Empty
/// when `squeue` is not installed or the sweep was never submitted.
pub fn queued_runs(sweep: &Sweep) -> Vec<(String, String)> {
    let Some(by_task) = task_states(sweep, false) else {
        return Vec::new();
    };
    let mut queued = Vec::new();
    for job in &sweep.slurm_jobs {
        for task in array_indices(&job.array) {
            let id = format!("{}_{task}", job.id);
            if let (Some(run), Some(state)) = (job.run_of_task(task, sweep), by_task.get(&id)) {
                queued.push((run, format!("{id} {state}")));
            }
        }
    }
    queued.sort();
    queued
}

/// `JOB_TASK` -> state of the tasks of the sweep's jobs that `squeue` lists, and with
/// `accounting` those `sacct` knows of (the ended ones).
fn task_states(sweep: &Sweep, accounting: bool) -> Option<HashMap<String, String>> {
    if sweep.slurm_jobs.is_empty() {
        return None;
    }
    let ids: Vec<&str> = sweep.slurm_jobs.iter().map(|j| j.id.as_str()).collect();
    // An id Slurm has forgotten makes squeue exit 1: what it lists is read all the same.
    let squeue = Command::new("squeue")
        .args(["-h", "-r", "-o", "%i|%T", "-j", &ids.join(",")])
        .stderr(Stdio::null())
        .output()
        .ok()?;
    let mut by_task: HashMap<String, String> = HashMap::new();
    let mut parse = |text: &[u8]| {
        for line in String::from_utf8_lossy(text).lines() {
            if let Some((task, state)) = line.trim().split_once('|') {
                let state = state.split_whitespace().next().unwrap_or("").to_string();
                by_task.entry(task.to_string()).or_insert(state);
            }
        }
    };
    parse(&squeue.stdout);
    if !accounting {
        return Some(by_task);
    }
    if let Ok(sacct) = Command::new("sacct")
        .args(["-n", "-X", "-P", "-o", "JobID,State", "-j", &ids.join(",")])
        .stderr(Stdio::null())
        .output()
    {
        if sacct.status.success() {
            parse(&sacct.stdout);
        }
    }
    Some(by_task)
}

/// Each run's (by its index in `sweep`) `JOB_TASK STATE` in the latest job that has a task for
/// it, the task found through that job's own map of tasks to runs; `ended` for a task that
/// `by_task` does not list.
pub fn run_states(sweep: &Sweep, by_task: &HashMap<String, String>) -> HashMap<usize, String> {
    let index_of: HashMap<String, usize> = sweep
        .runs
        .iter()
        .enumerate()
        .map(|(i, run)| (run.name(), i))
        .collect();
    let mut states = HashMap::new();
    for job in &sweep.slurm_jobs {
        for task in array_indices(&job.array) {
            let Some(run) = job.run_of_task(task, sweep).and_then(|r| index_of.get(&r)) else {
                continue;
            };
            let state = by_task
                .get(&format!("{}_{task}", job.id))
                .map_or("ended", String::as_str);
            // Later jobs replace earlier ones.
            states.insert(*run, format!("{}_{task} {state}", job.id));
        }
    }
    states
}
