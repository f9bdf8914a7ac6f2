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
    /// Episodes and frames of the runs that have ended, as they ended.
    pub(super) ended: HashMap<usize, (u64, u64)>,
    /// The runs that were done before the sweep started.
    pub(super) done_before: Vec<usize>,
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
            done_before: (0..sweep.runs.len())
                .filter(|i| !todo.contains(i))
                .collect(),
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
            // A run with a frame budget stops at it long before its episodes (experiments
            // that stop at frames give a nominal 1,000,000 episodes): its bar counts frames.
            let (len, template) = match run.max_frames {
                Some(frames) => (
                    frames,
                    "{prefix:>18} [{bar:30}] {human_pos}/{human_len} frames | {msg}",
                ),
                None => (
                    run.episodes,
                    "{prefix:>18} [{bar:30}] {pos}/{len} ep | {msg}",
                ),
            };
            let bar = multi.add(ProgressBar::new(len));
            bar.set_style(
                ProgressStyle::with_template(template)
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            bar.set_prefix(run.name());
            if run.max_frames.is_none() {
                bar.set_position(self.start_episodes.get(&index).copied().unwrap_or(0));
            }
            bar.set_message("starting");
            bar
        })
    }

    pub(super) fn update(&self, sweep: &Sweep, run: &Running) {
        if let Some(bar) = &run.bar {
            match sweep.runs[run.index].max_frames {
                Some(_) => {
                    bar.set_position(run.tail.frames);
                    bar.set_message(format!(
                        "episode {} | {}",
                        run.tail.episodes,
                        run_message(&run.tail)
                    ));
                }
                None => {
                    bar.set_position(run.tail.episodes);
                    bar.set_message(run_message(&run.tail));
                }
            }
        }
    }

    pub(super) fn finish(&mut self, sweep: &Sweep, run: &Running, outcome: &Outcome) {
        self.ended.insert(
            run.index,
            (
                completed_episodes(&sweep.run_dir(run.index)),
                run.tail.frames,
            ),
        );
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
                "{name}: done: {} episodes, {} frames{reward}",
                run.tail.episodes, run.tail.frames
            )),
            Outcome::Stopped => {
                let of = match sweep.runs[run.index].max_frames {
                    Some(frames) => format!(
                        "{} episodes ({} of {frames} frames)",
                        run.tail.episodes, run.tail.frames
                    ),
                    None => format!("{} of {total} episodes", run.tail.episodes),
                };
                self.event(&format!("{name}: stopped after {of}, checkpoint written"))
            }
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
        now.extend(self.ended.iter().map(|(i, (n, _))| (*i, *n)));
        for run in running {
            now.insert(run.index, run.tail.episodes);
        }
        let episodes: u64 = now.values().sum();
        let gained = episodes.saturating_sub(self.start_total);
        let seconds = self.started.elapsed().as_secs_f64();
        // Runs with a frame budget end at it, long before their nominal episodes: until one
        // has a rate of frames, the sweep has no estimate.
        let frames = self.frames_done(sweep, running);
        let frames_bound = frames.and_then(|played| Self::frames_bound(sweep, running, played));
        let eta =
            if gained > 0 && !running.is_empty() && (frames_bound.is_some() || frames.is_none()) {
                let remaining = self.total_episodes.saturating_sub(episodes) as f64;
                let mut eta = remaining * seconds / gained as f64;
                if let Some(bound) = self.time_bound(sweep, running, waiting) {
                    eta = eta.min(bound);
                }
                if let Some(bound) = frames_bound {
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
        match frames {
            Some((done, budget)) => line.push_str(&format!(
                " | {episodes} episodes, {:.1}/{:.1} M frames | {eta}",
                done as f64 / 1e6,
                budget as f64 / 1e6
            )),
            None => line.push_str(&format!(
                " | {episodes}/{} episodes | {eta}",
                self.total_episodes
            )),
        }
        line
    }

    /// Frames played and frames budgeted over all runs, when every run stops at a frame
    /// budget: runs done before the sweep count as their budget, waiting ones as none.
    fn frames_done(&self, sweep: &Sweep, running: &[Running]) -> Option<(u64, u64)> {
        let budgets: Vec<u64> = sweep
            .runs
            .iter()
            .map(|r| r.max_frames)
            .collect::<Option<_>>()?;
        let mut done: u64 = self.done_before.iter().map(|&i| budgets[i]).sum();
        done += self.ended.values().map(|(_, frames)| frames).sum::<u64>();
        done += running.iter().map(|r| r.tail.frames).sum::<u64>();
        Some((done, budgets.iter().sum()))
    }

    /// The most seconds the sweep has left when every run stops at a frame budget, given the
    /// frames played and budgeted ([`Self::frames_done`]): the frames its runs have left at
    /// the frames/s the running runs play now.
    fn frames_bound(sweep: &Sweep, running: &[Running], (done, budget): (u64, u64)) -> Option<f64> {
        // A run just started has no rate yet: the others' stand for the sweep's.
        let rates: Vec<(u64, f64)> = running
            .iter()
            .filter_map(|r| {
                let left = sweep.runs[r.index]
                    .max_frames?
                    .saturating_sub(r.tail.frames);
                Some((left, r.tail.frames_per_s()?))
            })
            .collect();
        frames_left_seconds(&rates, budget.saturating_sub(done))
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
                    let spec = &sweep.runs[run.index];
                    let progress = match spec.max_frames {
                        Some(frames) => format!(
                            "episode {}, {:.2}/{:.2} M frames",
                            run.tail.episodes,
                            run.tail.frames as f64 / 1e6,
                            frames as f64 / 1e6
                        ),
                        None => format!("episode {}/{}", run.tail.episodes, spec.episodes),
                    };
                    eprintln!("  {}: {progress} | {}", spec.name(), run_message(&run.tail));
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

/// Seconds until `frames_left` frames are played by runs that play as `running` do (each
/// run's frames left and frames/s), at least the longest running run's own: none while no
/// run has a rate yet.
pub(super) fn frames_left_seconds(running: &[(u64, f64)], frames_left: u64) -> Option<f64> {
    let throughput: f64 = running.iter().map(|(_, fps)| fps).sum();
    if running.is_empty() || throughput <= 0.0 {
        return None;
    }
    let longest = running
        .iter()
        .filter(|(_, fps)| *fps > 0.0)
        .map(|(left, fps)| *left as f64 / fps)
        .fold(0.0, f64::max);
    Some((frames_left as f64 / throughput).max(longest))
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
