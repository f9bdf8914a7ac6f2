//! The local executor: each run a process of this program, a few at a time.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use indicatif::ProgressBar;

use super::display::Board;
use super::progress::log_tail;
use super::{Sweep, ATTEMPT_MARK, LOG_FILE};
use crate::metrics::EpisodeRecord;
use crate::run_dir::RunDir;

/// The counts of Ctrl-C (SIGINT) and SIGTERM this process received; [`run_local`] passes each
/// on to every run it has going.
#[derive(Clone, Copy)]
pub struct Signals {
    pub ctrl_c: &'static AtomicUsize,
    pub terminate: &'static AtomicUsize,
}

impl Signals {
    pub(super) fn received(&self) -> (usize, usize) {
        (
            self.ctrl_c.load(Ordering::SeqCst),
            self.terminate.load(Ordering::SeqCst),
        )
    }
}

/// How a run ended under [`run_local`].
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Done,
    /// Stopped before its last episode, its checkpoint written: on a signal or after
    /// --max-minutes.
    Stopped,
    /// Quit at once (a second Ctrl-C, or a signal before it could stop cleanly): it keeps its
    /// last checkpoint.
    Quit,
    /// Never started: the sweep was stopped first.
    NotStarted,
    /// Failed: how it exited and the last lines of its log.
    Failed(String),
}

/// What [`run_local`] did: each run's outcome, by index.
#[derive(Debug, Clone)]
pub struct LocalReport {
    pub outcomes: Vec<(usize, Outcome)>,
    /// Ctrl-C was pressed twice: the runs were told to quit at once.
    pub quit: bool,
}

impl LocalReport {
    pub fn count(&self, wanted: fn(&Outcome) -> bool) -> usize {
        self.outcomes.iter().filter(|(_, o)| wanted(o)).count()
    }
}

/// A run being trained by a child process.
pub(super) struct Running {
    pub(super) index: usize,
    pub(super) child: Child,
    pub(super) tail: MetricsTail,
    pub(super) bar: Option<ProgressBar>,
    /// Ctrl-Cs and SIGTERMs passed on to it so far.
    pub(super) sent: (usize, usize),
    /// When its process started.
    pub(super) started: Instant,
}

/// Trains the runs `todo` of `sweep`, each as a process of its command, `jobs` at a time,
/// showing the whole sweep (live on a terminal when `live`, else plain lines). Every Ctrl-C
/// and SIGTERM this process receives is passed on to each running run (a run stops after its
/// update with a checkpoint written; a second Ctrl-C makes it quit at once); no run starts
/// after the first. A run that fails is reported with the end of its log and the others go on.
pub fn run_local(
    sweep: &Sweep,
    todo: &[usize],
    jobs: usize,
    live: bool,
    signals: Signals,
) -> Result<LocalReport> {
    let mut board = Board::new(sweep, todo, jobs, live);
    let mut waiting: VecDeque<usize> = todo.iter().copied().collect();
    let mut running: Vec<Running> = Vec::new();
    let mut outcomes: Vec<(usize, Outcome)> = Vec::new();
    let mut announced = false;
    loop {
        let (ctrl_c, terminate) = signals.received();
        let stopping = ctrl_c + terminate > 0;
        if stopping && !announced {
            announced = true;
            board.event(&stop_message(ctrl_c, waiting.len()));
            outcomes.extend(waiting.drain(..).map(|i| (i, Outcome::NotStarted)));
        }
        if ctrl_c == 2 && !running.is_empty() && running.iter().all(|r| r.sent.0 < 2) {
            board.event(
                "Ctrl-C again: every run still going quits at once, keeping its last checkpoint",
            );
        }
        for run in &mut running {
            forward(run, ctrl_c, terminate);
        }
        while !stopping && running.len() < jobs {
            let Some(index) = waiting.pop_front() else {
                break;
            };
            match start(sweep, index) {
                Ok(child) => {
                    let bar = board.start(sweep, index, child.id());
                    running.push(Running {
                        index,
                        child,
                        tail: MetricsTail::new(RunDir::new(sweep.run_dir(index)).metrics()),
                        bar,
                        sent: (0, 0),
                        started: Instant::now(),
                    });
                }
                Err(e) => {
                    let message = format!("{e:#}");
                    board.failed(&sweep.runs[index].name(), &message, &[], None);
                    outcomes.push((index, Outcome::Failed(message)));
                }
            }
        }
        running = poll(sweep, running, stopping, &mut board, &mut outcomes)?;
        board.tick(sweep, &running, waiting.len(), &outcomes);
        if running.is_empty() && waiting.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    board.close(sweep, &outcomes);
    outcomes.sort_by_key(|(i, _)| *i);
    Ok(LocalReport {
        outcomes,
        quit: signals.received().0 >= 2,
    })
}

/// What the sweep says when the first Ctrl-C (`ctrl_c` > 0) or SIGTERM arrives, with
/// `waiting` runs not yet started.
fn stop_message(ctrl_c: usize, waiting: usize) -> String {
    let how = if ctrl_c > 0 { "Ctrl-C" } else { "SIGTERM" };
    format!(
        "{how}: stopping; every running run stops after its current update and writes a \
         checkpoint{}{}",
        if ctrl_c > 0 {
            " (Ctrl-C again to quit at once)"
        } else {
            ""
        },
        if waiting == 0 {
            String::new()
        } else {
            format!("; {waiting} waiting run(s) not started")
        }
    )
}

/// Reads each running run's new rows and whether it has ended; the ended ones are reported
/// and their outcomes added to `outcomes`. Returns those still running.
fn poll(
    sweep: &Sweep,
    running: Vec<Running>,
    stopping: bool,
    board: &mut Board,
    outcomes: &mut Vec<(usize, Outcome)>,
) -> Result<Vec<Running>> {
    let mut still = Vec::new();
    for mut run in running {
        run.tail.poll();
        let status = run
            .child
            .try_wait()
            .with_context(|| format!("waiting for {}", sweep.runs[run.index].name()))?;
        match status {
            None => {
                board.update(sweep, &run);
                still.push(run);
            }
            Some(status) => {
                run.tail.poll();
                let outcome = classify(sweep, &run, status, stopping);
                board.finish(sweep, &run, &outcome);
                outcomes.push((run.index, outcome));
            }
        }
    }
    Ok(still)
}

/// Starts run `index`: its command, in its own process group (so that a terminal's Ctrl-C
/// reaches only the sweep, which passes it on), its output appended to its train.log.
pub(super) fn start(sweep: &Sweep, index: usize) -> Result<Child> {
    let run = &sweep.runs[index];
    let dir = sweep.run_dir(index);
    std::fs::create_dir_all(&dir).with_context(|| format!("could not create {}", dir.display()))?;
    let log_path = dir.join(LOG_FILE);
    let mut log = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("could not open {}", log_path.display()))?;
    writeln!(
        log,
        "{ATTEMPT_MARK}started by `sweep` (pid {}): {} ==",
        std::process::id(),
        run.command.join(" ")
    )
    .with_context(|| format!("could not write {}", log_path.display()))?;
    let mut command = Command::new(&run.command[0]);
    command
        .args(&run.command[1..])
        .current_dir(&sweep.workdir)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log);
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        command.process_group(0);
    }
    command
        .spawn()
        .with_context(|| format!("could not start {}", run.command[0]))
}

/// Passes on to a run the Ctrl-Cs and SIGTERMs it has not been sent yet.
pub(super) fn forward(run: &mut Running, ctrl_c: usize, terminate: usize) {
    #[cfg(unix)]
    {
        use nix::sys::signal::{kill, Signal};
        use nix::unistd::Pid;
        let pid = Pid::from_raw(run.child.id() as i32);
        while run.sent.0 < ctrl_c {
            let _ = kill(pid, Signal::SIGINT);
            run.sent.0 += 1;
        }
        while run.sent.1 < terminate {
            let _ = kill(pid, Signal::SIGTERM);
            run.sent.1 += 1;
        }
    }
    #[cfg(not(unix))]
    if ctrl_c + terminate > run.sent.0 + run.sent.1 {
        let _ = run.child.kill();
        run.sent = (ctrl_c, terminate);
    }
}

pub(super) fn classify(
    sweep: &Sweep,
    run: &Running,
    status: ExitStatus,
    stopping: bool,
) -> Outcome {
    let length = sweep.runs[run.index].length();
    if status.success() {
        return if RunDir::new(sweep.run_dir(run.index)).is_done(length) {
            Outcome::Done
        } else {
            Outcome::Stopped
        };
    }
    // Stopped on the way: a second Ctrl-C (exit 130), or a signal that came before the run
    // had its handlers in place.
    if stopping && (status.code() == Some(130) || killed_by_stop_signal(status)) {
        return Outcome::Quit;
    }
    let log = sweep.run_dir(run.index).join(LOG_FILE);
    let mut lines = vec![describe(status)];
    lines.extend(log_tail(&log, 6));
    Outcome::Failed(lines.join("\n"))
}

#[cfg(unix)]
pub(super) fn killed_by_stop_signal(status: ExitStatus) -> bool {
    use std::os::unix::process::ExitStatusExt;
    matches!(status.signal(), Some(s) if s == nix::libc::SIGINT || s == nix::libc::SIGTERM)
}

#[cfg(not(unix))]
pub(super) fn killed_by_stop_signal(_: ExitStatus) -> bool {
    false
}

pub(super) fn describe(status: ExitStatus) -> String {
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        if let Some(signal) = status.signal() {
            return format!("killed by signal {signal}");
        }
    }
    match status.code() {
        Some(code) => format!("exit status {code}"),
        None => "exited".to_string(),
    }
}

/// Follows a run's metrics.csv as it grows: the rows appended since the last look, read
/// whole lines at a time; starts over when the file is replaced (a resumed run rewrites it).
pub(super) struct MetricsTail {
    pub(super) path: PathBuf,
    pub(super) offset: u64,
    pub(super) identity: Option<(u64, u64)>,
    pub(super) episodes: u64,
    pub(super) frames: u64,
    pub(super) recent: VecDeque<f32>,
    /// When and at which frame count it was first read, for frames/s.
    pub(super) first: Option<(Instant, u64)>,
    pub(super) latest: Option<Instant>,
}

impl MetricsTail {
    pub(super) fn new(path: PathBuf) -> Self {
        Self {
            path,
            offset: 0,
            identity: None,
            episodes: 0,
            frames: 0,
            recent: VecDeque::new(),
            first: None,
            latest: None,
        }
    }

    pub(super) fn poll(&mut self) {
        let Ok(mut file) = File::open(&self.path) else {
            return;
        };
        let Ok(meta) = file.metadata() else {
            return;
        };
        let identity = file_identity(&meta);
        if Some(identity) != self.identity || meta.len() < self.offset {
            self.identity = Some(identity);
            self.offset = 0;
            self.recent.clear();
            self.first = None;
            self.latest = None;
        }
        if meta.len() == self.offset || file.seek(SeekFrom::Start(self.offset)).is_err() {
            return;
        }
        let mut bytes = Vec::new();
        if file.read_to_end(&mut bytes).is_err() {
            return;
        }
        let Some(end) = bytes.iter().rposition(|&b| b == b'\n') else {
            return;
        };
        self.offset += end as u64 + 1;
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .from_reader(&bytes[..=end]);
        for record in reader.deserialize::<EpisodeRecord>().flatten() {
            self.episodes = record.episode;
            self.frames = record.total_frames;
            if self.recent.len() == 100 {
                self.recent.pop_front();
            }
            self.recent.push_back(record.total_reward);
            self.latest = Some(Instant::now());
        }
        // The rate counts from the frames of the first look: a resumed run's file already
        // holds the frames of its earlier sessions.
        if let Some(latest) = self.latest {
            self.first.get_or_insert((latest, self.frames));
        }
    }

    pub(super) fn recent_reward(&self) -> Option<f32> {
        (!self.recent.is_empty())
            .then(|| self.recent.iter().sum::<f32>() / self.recent.len() as f32)
    }

    pub(super) fn frames_per_s(&self) -> Option<f64> {
        let (t0, f0) = self.first?;
        let seconds = self.latest?.duration_since(t0).as_secs_f64();
        (seconds > 1.0).then(|| (self.frames - f0.min(self.frames)) as f64 / seconds)
    }
}

#[cfg(unix)]
pub(super) fn file_identity(meta: &std::fs::Metadata) -> (u64, u64) {
    use std::os::unix::fs::MetadataExt;
    (meta.dev(), meta.ino())
}

#[cfg(not(unix))]
pub(super) fn file_identity(_: &std::fs::Metadata) -> (u64, u64) {
    (0, 0)
}
