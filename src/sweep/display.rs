//! One display of the whole sweep: runs done / running / waiting, each running run's
//! episode and recent reward, an ETA; plain lines when not on a terminal.

use std::collections::HashMap;
use std::path::Path;
use std::time::{Duration, Instant};

use indicatif::{
    FormattedDuration, HumanDuration, MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle,
};

use super::local::{MetricsTail, Outcome, Running};
use super::progress::{completed_episodes, newest_checkpoint};
use super::{Sweep, LOG_FILE};

/// The display of a whole local sweep: on a terminal a line for the sweep and a bar per
/// running run; otherwise plain lines, for events and every [`PLAIN_EVERY`].
pub(super) struct Board {
    pub(super) multi: Option<MultiProgress>,
    pub(super) header: Option<ProgressBar>,
    pub(super) started: Instant,
    pub(super) last_plain: Instant,
    /// Episodes of every run of the sweep when it started, and their sum.
    pub(super) start_episodes: HashMap<usize, u64>,
    pub(super) start_total: u64,
    /// Every run's episodes in all, for the ETA.
    pub(super) total_episodes: u64,
    /// Episodes of the runs that have ended, as they ended.
    pub(super) ended: HashMap<usize, u64>,
    /// Runs at a time, for the ETA of a sweep whose runs stop after --max-minutes.
    pub(super) jobs: usize,
}

pub(super) const PLAIN_EVERY: Duration = Duration::from_secs(15);

impl Board {
    pub(super) fn new(sweep: &Sweep, todo: &[usize], jobs: usize, live: bool) -> Self {
        let multi = live.then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stderr()));
        let header = multi.as_ref().map(|m| {
            let bar = m.add(ProgressBar::new_spinner());
            bar.set_style(ProgressStyle::with_template("{msg}").expect("valid template"));
            bar
        });
        let start_episodes: HashMap<usize, u64> = (0..sweep.runs.len())
            .map(|i| (i, completed_episodes(&sweep.run_dir(i))))
            .collect();
        let start_total = start_episodes.values().sum();
        let board = Self {
            multi,
            header,
            started: Instant::now(),
            last_plain: Instant::now(),
            start_episodes,
            start_total,
            total_episodes: sweep.runs.iter().map(|r| r.episodes).sum(),
            ended: HashMap::new(),
            jobs: jobs.max(1),
        };
        let done = sweep.runs.len() - todo.len();
        board.event(&format!(
            "sweep {}: {} runs ({} agent(s) x {} seed(s)) in {}{}",
            sweep.experiment,
            sweep.runs.len(),
            sweep.agents.len(),
            sweep.seeds.len(),
            sweep.dir.display(),
            if done > 0 {
                format!(", {done} already done")
            } else {
                String::new()
            }
        ));
        board
    }

    pub(super) fn event(&self, line: &str) {
        match &self.multi {
            Some(multi) => {
                let _ = multi.println(line);
            }
            None => eprintln!("{line}"),
        }
    }

    pub(super) fn start(&self, sweep: &Sweep, index: usize, pid: u32) -> Option<ProgressBar> {
        let run = &sweep.runs[index];
        let log = sweep.run_dir(index).join(LOG_FILE);
        self.event(&format!(
            "{}: started (pid {pid}), output in {}",
            run.name(),
            log.display()
        ));
        self.multi.as_ref().map(|multi| {
            let bar = multi.add(ProgressBar::new(run.episodes));
            bar.set_style(
                ProgressStyle::with_template("{prefix:>18} [{bar:30}] {pos}/{len} ep | {msg}")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            bar.set_prefix(run.name());
            bar.set_position(self.start_episodes.get(&index).copied().unwrap_or(0));
            bar.set_message("starting");
            bar
        })
    }

    pub(super) fn update(&self, run: &Running) {
        if let Some(bar) = &run.bar {
            bar.set_position(run.tail.episodes);
            bar.set_message(run_message(&run.tail));
        }
    }

    pub(super) fn finish(&mut self, sweep: &Sweep, run: &Running, outcome: &Outcome) {
        self.ended
            .insert(run.index, completed_episodes(&sweep.run_dir(run.index)));
        if let (Some(bar), Some(multi)) = (&run.bar, &self.multi) {
            bar.finish_and_clear();
            multi.remove(bar);
        }
        let name = sweep.runs[run.index].name();
        let total = sweep.runs[run.index].episodes;
        let reward = run
            .tail
            .recent_reward()
            .map_or(String::new(), |r| format!(", reward(100) {r:+.2}"));
        match outcome {
            Outcome::Done => self.event(&format!(
                "{name}: done: {total} episodes, {} frames{reward}",
                run.tail.frames
            )),
            Outcome::Stopped => self.event(&format!(
                "{name}: stopped after {} of {total} episodes, checkpoint written",
                run.tail.episodes
            )),
            Outcome::Failed(message) => {
                let log = sweep.run_dir(run.index).join(LOG_FILE);
                let mut lines = message.lines();
                let how = lines.next().unwrap_or("failed");
                let rest: Vec<&str> = lines.collect();
                self.failed(&name, how, &rest, Some(&log));
            }
            Outcome::Quit => self.event(&format!(
                "{name}: quit at once; its last checkpoint is kept (episode {})",
                newest_checkpoint(&sweep.run_dir(run.index))
            )),
            Outcome::NotStarted => {}
        }
    }

    pub(super) fn failed(&self, name: &str, how: &str, lines: &[&str], log: Option<&Path>) {
        let mut text = format!("{name}: FAILED ({how})");
        for line in lines {
            text.push_str(&format!("\n    {line}"));
        }
        if let Some(log) = log {
            text.push_str(&format!("\n    whole output: {}", log.display()));
        }
        self.event(&text);
    }

    /// The sweep's line: runs done / running / waiting / failed, episodes, ETA.
    pub(super) fn summary(
        &self,
        sweep: &Sweep,
        running: &[Running],
        waiting: usize,
        outcomes: &[(usize, Outcome)],
    ) -> String {
        let done = sweep.runs.len() - running.len() - waiting - outcomes.len()
            + outcomes.iter().filter(|(_, o)| *o == Outcome::Done).count();
        let failed = outcomes
            .iter()
            .filter(|(_, o)| matches!(o, Outcome::Failed(_)))
            .count();
        let stopped = outcomes
            .iter()
            .filter(|(_, o)| matches!(o, Outcome::Stopped | Outcome::Quit))
            .count();
        let not_started = outcomes
            .iter()
            .filter(|(_, o)| *o == Outcome::NotStarted)
            .count();
        // Episodes of every run now: the running ones from their metrics, the others as they
        // ended or began.
        let mut now: HashMap<usize, u64> = self.start_episodes.clone();
        now.extend(self.ended.iter().map(|(i, n)| (*i, *n)));
        for run in running {
            now.insert(run.index, run.tail.episodes);
        }
        let episodes: u64 = now.values().sum();
        let gained = episodes.saturating_sub(self.start_total);
        let seconds = self.started.elapsed().as_secs_f64();
        let eta = if gained > 0 && !running.is_empty() {
            let remaining = self.total_episodes.saturating_sub(episodes) as f64;
            let mut eta = remaining * seconds / gained as f64;
            if let Some(bound) = self.time_bound(sweep, running, waiting) {
                eta = eta.min(bound);
            }
            format!("ETA {}", HumanDuration(Duration::from_secs_f64(eta)))
        } else {
            "ETA -".to_string()
        };
        let mut line = format!(
            "sweep {}: {done} done, {} running, {waiting} waiting",
            sweep.experiment,
            running.len()
        );
        if stopped > 0 {
            line.push_str(&format!(", {stopped} stopped"));
        }
        if not_started > 0 {
            line.push_str(&format!(", {not_started} not started"));
        }
        if failed > 0 {
            line.push_str(&format!(", {failed} failed"));
        }
        line.push_str(&format!(
            " | {episodes}/{} episodes | {eta}",
            self.total_episodes
        ));
        line
    }

    /// The most seconds the sweep has left when its runs stop after --max-minutes: what the
    /// running runs have left of their minutes, and the waiting runs' minutes, shared by the
    /// runs at a time. (A resumed run's earlier minutes are not taken off: a bound.)
    fn time_bound(&self, sweep: &Sweep, running: &[Running], waiting: usize) -> Option<f64> {
        let limit = sweep.max_minutes? * 60.0;
        let left: f64 = running
            .iter()
            .map(|r| (limit - r.started.elapsed().as_secs_f64()).max(0.0))
            .sum();
        let longest_left = running
            .iter()
            .map(|r| (limit - r.started.elapsed().as_secs_f64()).max(0.0))
            .fold(0.0, f64::max);
        Some(((left + waiting as f64 * limit) / self.jobs as f64).max(longest_left))
    }

    pub(super) fn tick(
        &mut self,
        sweep: &Sweep,
        running: &[Running],
        waiting: usize,
        outcomes: &[(usize, Outcome)],
    ) {
        let line = self.summary(sweep, running, waiting, outcomes);
        match &self.header {
            Some(header) => header.set_message(line),
            None if self.last_plain.elapsed() >= PLAIN_EVERY && !running.is_empty() => {
                eprintln!("{line}");
                for run in running {
                    eprintln!(
                        "  {}: episode {}/{} | {}",
                        sweep.runs[run.index].name(),
                        run.tail.episodes,
                        sweep.runs[run.index].episodes,
                        run_message(&run.tail)
                    );
                }
                self.last_plain = Instant::now();
            }
            None => {}
        }
    }

    pub(super) fn close(&self, sweep: &Sweep, outcomes: &[(usize, Outcome)]) {
        let line = self.summary(sweep, &[], 0, outcomes);
        let line = match line.rsplit_once(" | ETA") {
            Some((head, _)) => format!(
                "{head} | took {}",
                FormattedDuration(self.started.elapsed())
            ),
            None => line,
        };
        if let Some(header) = &self.header {
            header.finish_and_clear();
        }
        self.event(&line);
    }
}

pub(super) fn run_message(tail: &MetricsTail) -> String {
    let reward = tail
        .recent_reward()
        .map_or("reward(100) -".to_string(), |r| {
            format!("reward(100) {r:+6.2}")
        });
    match tail.frames_per_s() {
        Some(fps) => format!("{reward} | {fps:>6.0} frames/s"),
        None => reward,
    }
}
