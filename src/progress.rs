//! Progress of training agents: a live bar per agent on a terminal, plain lines otherwise.

use std::collections::VecDeque;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::metrics::EpisodeRecord;

/// Where the progress of one or more agents is shown.
#[derive(Clone)]
pub struct ProgressBoard {
    bars: Option<MultiProgress>,
}

impl ProgressBoard {
    /// Live bars when stderr is a terminal, plain log lines otherwise.
    pub fn new() -> Self {
        let live = std::io::stderr().is_terminal();
        Self {
            bars: live.then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stderr())),
        }
    }

    /// Plain lines only (tests, scripts).
    pub fn plain() -> Self {
        Self { bars: None }
    }

    /// Nothing shown (runs whose progress is not the point, as `bench`'s): bars drawn nowhere.
    pub fn hidden() -> Self {
        Self {
            bars: Some(MultiProgress::with_draw_target(ProgressDrawTarget::hidden())),
        }
    }

    /// A progress line for `agent`, `done` of `total` episodes done.
    pub fn agent(&self, agent: &str, done: u64, total: u64) -> AgentProgress {
        let bar = self.bars.as_ref().map(|multi| {
            let bar = multi.add(ProgressBar::new(total));
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix:>8} [{bar:30}] {pos}/{len} ep | {msg} | ETA {eta}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            bar.set_prefix(agent.to_string());
            bar.set_position(done);
            bar
        });
        AgentProgress {
            agent: agent.to_string(),
            total,
            max_frames: None,
            bar,
            recent: VecDeque::with_capacity(100),
            last_line: None,
            started: Instant::now(),
            start_frames: None,
        }
    }
}

impl Default for ProgressBoard {
    fn default() -> Self {
        Self::new()
    }
}

/// Progress of one agent.
pub struct AgentProgress {
    agent: String,
    total: u64,
    /// The frames the run stops at, if it has a budget: the bar then counts frames.
    max_frames: Option<u64>,
    bar: Option<ProgressBar>,
    recent: VecDeque<f32>,
    last_line: Option<Instant>,
    started: Instant,
    /// The run's frame count when this progress line started (runs may resume).
    start_frames: Option<u64>,
}

const PLAIN_EVERY: Duration = Duration::from_secs(15);

impl AgentProgress {
    /// Counts frames toward `max_frames` instead of episodes, when the run has a frame budget:
    /// such a run stops at it long before its episodes (experiments that stop at frames give
    /// a nominal 1,000,000 episodes), so its bar and ETA follow the frames.
    pub fn with_frame_budget(mut self, max_frames: Option<u64>) -> Self {
        self.max_frames = max_frames;
        if let (Some(frames), Some(bar)) = (max_frames, &self.bar) {
            bar.set_length(frames);
            bar.set_position(0);
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix:>8} [{bar:30}] {human_pos}/{human_len} frames | {msg} | ETA {eta}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
        }
        self
    }

    /// Mean total reward of the last 100 episodes.
    pub fn mean_recent_reward(&self) -> f32 {
        self.recent.iter().sum::<f32>() / self.recent.len().max(1) as f32
    }

    pub fn episode(&mut self, record: &EpisodeRecord) {
        if self.recent.len() == 100 {
            self.recent.pop_front();
        }
        self.recent.push_back(record.total_reward);
        let now = Instant::now();
        let start_frames = *self
            .start_frames
            .get_or_insert(record.total_frames - record.episode_frames);
        let seconds = now.duration_since(self.started).as_secs_f64().max(1e-9);
        let fps = (record.total_frames - start_frames) as f64 / seconds;
        let message = format!(
            "reward(100) {:+6.2} | {:>6.0} frames/s",
            self.mean_recent_reward(),
            fps
        );
        match (&self.bar, self.max_frames) {
            (Some(bar), Some(_)) => {
                bar.set_position(record.total_frames);
                bar.set_message(format!("episode {} | {message}", record.episode));
            }
            (Some(bar), None) => {
                bar.set_position(record.episode);
                bar.set_message(message);
            }
            (None, max_frames) => {
                let due = self
                    .last_line
                    .is_none_or(|t| now.duration_since(t) >= PLAIN_EVERY);
                if due || record.episode == self.total {
                    let progress = match max_frames {
                        Some(frames) => format!(
                            "episode {}, {:.2}/{:.2} M frames",
                            record.episode,
                            record.total_frames as f64 / 1e6,
                            frames as f64 / 1e6
                        ),
                        None => format!("episode {}/{}", record.episode, self.total),
                    };
                    eprintln!(
                        "{}: {progress} | reward {:+} | {message}",
                        self.agent, record.total_reward
                    );
                    self.last_line = Some(now);
                }
            }
        }
    }

    pub fn finish(&self, note: &str) {
        match &self.bar {
            Some(bar) => bar.finish_with_message(note.to_string()),
            None => eprintln!("{}: {note}", self.agent),
        }
    }
}
