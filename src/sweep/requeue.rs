//! A Slurm task at its time limit puts itself back in the queue.
//!
//! The sweep's script asks Slurm for SIGTERM [`SIGNAL_LEAD_S`] seconds before the time limit
//! (`--signal=B:TERM@...`); the run stops and writes its checkpoint. Left at that, the task
//! ends and Slurm counts it COMPLETED: nothing brings it back. So a run stopped by SIGTERM with
//! work left asks Slurm what sent it: a task still RUNNING with about the lead time left was
//! sent it by its time limit, and requeues itself (`scontrol requeue`), to resume from its
//! checkpoint; any other SIGTERM (a user's `scancel`, a preemption, which a cluster that
//! requeues preempted jobs requeues itself) only stops the run. (A user's own SIGTERM in the
//! last minutes before the limit is taken for the limit's: it requeues too.)

use std::process::Command;

use anyhow::{bail, Context, Result};

use super::SIGNAL_LEAD_S;

/// Seconds beyond the lead that still count as the time limit's signal: Slurm may send it up
/// to 60 s early (its checks are periodic), and the update under way and the checkpoint take
/// some more.
const LEAD_MARGIN_S: u64 = 90;

/// What a requeue check found.
#[derive(Debug, PartialEq, Eq)]
pub enum Requeue {
    /// Not a Slurm task (no `SLURM_JOB_ID`).
    NotSlurm,
    /// A Slurm task whose SIGTERM did not come from its time limit: `state`, `left` seconds.
    NotTimeLimit { state: String, left: Option<u64> },
    /// Requeued: Slurm starts the task again, and it resumes from its checkpoint.
    Requeued { job: String, left: u64 },
}

/// What the sweep's batch script sets for the program it starts: only a sweep's own task
/// requeues itself, never a `train` that a user's own job script or a local `sweep` inside a
/// Slurm job started.
pub const TASK_MARK: &str = "PIXEL_PERFECT_SWEEP_TASK";

/// This process's own Slurm task: `ARRAYJOB_TASK` for a task of an array (the first task's
/// `SLURM_JOB_ID` is the array's, which names every task), else the job id.
fn own_task() -> Option<String> {
    let var = |name: &str| std::env::var(name).ok().filter(|v| !v.is_empty());
    match (var("SLURM_ARRAY_JOB_ID"), var("SLURM_ARRAY_TASK_ID")) {
        (Some(array), Some(task)) => Some(format!("{array}_{task}")),
        _ => var("SLURM_JOB_ID"),
    }
}

/// Called after a run stopped on SIGTERM with work left: requeues this process's Slurm task
/// if it is a sweep's task ([`TASK_MARK`]) and its time limit sent the signal. An error is a
/// requeue that was due and failed, or a task whose state Slurm would not tell.
pub fn requeue_at_time_limit() -> Result<Requeue> {
    let (Some(job), Ok(_)) = (own_task(), std::env::var(TASK_MARK)) else {
        return Ok(Requeue::NotSlurm);
    };
    let squeue = Command::new("squeue")
        .args(["-h", "-j", &job, "-o", "%T %L"])
        .output()
        .with_context(|| format!("could not run squeue for Slurm job {job}"))?;
    let text = String::from_utf8_lossy(&squeue.stdout);
    if !squeue.status.success() || text.trim().lines().count() != 1 {
        bail!(
            "stopped by SIGTERM, and `squeue -j {job}` could not say whether it was this task's \
             time limit ({} {}): the task is not requeued; continue the run with `sweep ... \
             --resume`",
            String::from_utf8_lossy(&squeue.stderr).trim(),
            text.trim()
        );
    }
    let mut words = text.split_whitespace();
    let state = words.next().unwrap_or("").to_string();
    let left = words.next().and_then(parse_time_left);
    let due = state == "RUNNING" && left.is_some_and(|s| s <= SIGNAL_LEAD_S + LEAD_MARGIN_S);
    if !due {
        return Ok(Requeue::NotTimeLimit { state, left });
    }
    let requeue = Command::new("scontrol")
        .args(["requeue", &job])
        .output()
        .with_context(|| format!("could not run scontrol to requeue Slurm job {job}"))?;
    if !requeue.status.success() {
        bail!(
            "Slurm job {job} is at its time limit and `scontrol requeue {job}` failed ({}): \
             continue the run with `sweep ... --resume`",
            String::from_utf8_lossy(&requeue.stderr).trim()
        );
    }
    Ok(Requeue::Requeued {
        job,
        left: left.unwrap_or(0),
    })
}

/// Seconds in squeue's `%L` (time left): `[days-][hours:]minutes:seconds`; `None` for
/// `UNLIMITED`, `NOT_SET`, `INVALID` or anything else.
pub fn parse_time_left(text: &str) -> Option<u64> {
    let (days, clock) = match text.split_once('-') {
        Some((days, clock)) => (days.parse::<u64>().ok()?, clock),
        None => (0, text),
    };
    let parts: Vec<u64> = clock
        .split(':')
        .map(|p| p.parse::<u64>().ok())
        .collect::<Option<_>>()?;
    let (h, m, s) = match parts[..] {
        [m, s] => (0, m, s),
        [h, m, s] => (h, m, s),
        _ => return None,
    };
    (m < 60 && s < 60).then_some(((days * 24 + h) * 60 + m) * 60 + s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_left_as_squeue_writes_it() {
        assert_eq!(parse_time_left("1:55"), Some(115));
        assert_eq!(parse_time_left("0:07"), Some(7));
        assert_eq!(parse_time_left("2:03:04"), Some(7384));
        assert_eq!(parse_time_left("1-00:00:01"), Some(86_401));
        for not in [
            "UNLIMITED",
            "NOT_SET",
            "INVALID",
            "",
            "1:75",
            "5",
            "1-2",
            "a:b",
        ] {
            assert_eq!(parse_time_left(not), None, "{not}");
        }
    }
}
