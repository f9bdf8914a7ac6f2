//! TensorBoard event files: each run directory holds one, `events.out.tfevents.<unix
//! seconds>.<host>.pixel-perfect`. Every scalar is stepped by emulator frames (the row's
//! `total_frames`: CleanRL's `global_step`, Stable-Baselines3's timesteps), so that runs of
//! REINFORCE, A2C and PPO, and runs batched differently, line up in one chart; the episode and
//! update counts are scalars of their own. Per episode: `episode/total_reward`, `episode/loss`,
//! `episode/steps`, `episode/frames_per_s`, `episode/episodes` (its number, as in
//! `metrics.csv`); per evaluation during training: `eval/<sampled|greedy>/win_rate`,
//! `.../score` (mean points for minus against) and `.../episodes` (episodes trained, as in
//! `evaluations.csv`); with A2C and PPO, per update: `update/policy_loss`, `update/value_loss`,
//! `update/entropy`, `update/approx_kl`, `update/clip_fraction`, `update/explained_variance`,
//! `update/learning_rate`, `update/grad_norm` (CleanRL's diagnostics), `update/updates` (its
//! number, as in `updates.csv`) and `update/episodes`.
//!
//! `metrics.csv`, `evaluations.csv` and `updates.csv` are the source of truth. When a run starts or resumes,
//! [`RunEvents::open`] writes a fresh event file holding the points of the rows kept, renames
//! it into place and only then deletes the run's older event files, so that a resumed run
//! neither repeats the points of replayed episodes nor loses any, and a crash never leaves
//! the run without an event file. Only files of this program's own name (ending in
//! [`OWN_SUFFIX`]) are replaced: another tool's event file in the run directory is left as it is. Live points are then appended through a buffer, flushed
//! when the CSV logs are synced (checkpoints and the end of the run).
//!
//! The format: a sequence of TFRecords (u64 length little-endian, its masked CRC-32C, the
//! data, its masked CRC-32C), each an `Event` protobuf, the first one naming the file version.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};

use crate::checkpoint::Counters;
use crate::metrics::{read_rows, CsvRow, EpisodeRecord, EvaluationRecord, UpdateRecord};
use crate::run_dir::RunDir;

/// How every event file's name starts.
pub const FILE_PREFIX: &str = "events.out.tfevents.";
/// How the name of every event file this program writes ends (TensorBoard reads any file with
/// "tfevents" in its name).
pub const OWN_SUFFIX: &str = ".pixel-perfect";
/// The file version TensorBoard expects in the first event.
pub const FILE_VERSION: &str = "brain.Event:2";
/// Where a new event file is written before it is renamed into place (no "tfevents" in its
/// name, so TensorBoard ignores one a crash left behind).
const PARTIAL_FILE: &str = ".tensorboard.partial";

/// CRC-32C of `data`, masked as TFRecord framing stores it.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    (crc.rotate_right(15)).wrapping_add(0xa282_ead8)
}

/// `data` framed as one TFRecord.
pub fn record(data: &[u8]) -> Vec<u8> {
    let length = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&length);
    out.extend_from_slice(&masked_crc32c(&length).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// The few protobuf encodings an `Event` needs.
mod proto {
    const VARINT: u32 = 0;
    const FIXED64: u32 = 1;
    const LENGTH_DELIMITED: u32 = 2;
    const FIXED32: u32 = 5;

    pub fn varint(out: &mut Vec<u8>, mut value: u64) {
        while value >= 0x80 {
            out.push(value as u8 | 0x80);
            value >>= 7;
        }
        out.push(value as u8);
    }

    fn key(out: &mut Vec<u8>, field: u32, wire_type: u32) {
        varint(out, u64::from(field << 3 | wire_type));
    }

    pub fn int64(out: &mut Vec<u8>, field: u32, value: i64) {
        key(out, field, VARINT);
        varint(out, value as u64);
    }

    pub fn double(out: &mut Vec<u8>, field: u32, value: f64) {
        key(out, field, FIXED64);
        out.extend_from_slice(&value.to_le_bytes());
    }

    pub fn float(out: &mut Vec<u8>, field: u32, value: f32) {
        key(out, field, FIXED32);
        out.extend_from_slice(&value.to_le_bytes());
    }

    pub fn bytes(out: &mut Vec<u8>, field: u32, value: &[u8]) {
        key(out, field, LENGTH_DELIMITED);
        varint(out, value.len() as u64);
        out.extend_from_slice(value);
    }
}

/// `Event { wall_time, file_version }`, the first event of a file.
pub fn file_version_event(wall_time: f64) -> Vec<u8> {
    let mut event = Vec::new();
    proto::double(&mut event, 1, wall_time);
    proto::bytes(&mut event, 3, FILE_VERSION.as_bytes());
    event
}

/// `Event { wall_time, step, summary: Summary { value: [Value { tag, simple_value }] } }`.
pub fn scalar_event(wall_time: f64, step: i64, tag: &str, value: f32) -> Vec<u8> {
    let mut summary_value = Vec::new();
    proto::bytes(&mut summary_value, 1, tag.as_bytes());
    proto::float(&mut summary_value, 2, value);
    let mut summary = Vec::new();
    proto::bytes(&mut summary, 1, &summary_value);
    let mut event = Vec::new();
    proto::double(&mut event, 1, wall_time);
    if step != 0 {
        proto::int64(&mut event, 2, step);
    }
    proto::bytes(&mut event, 5, &summary);
    event
}

/// Frames per second of training time for each episode. The episodes that end in one update
/// have their rows written together, at the update's end, all with its `wall_clock_s`: so each
/// gets the frames of those episodes over the time since the previous such group of rows. With
/// REINFORCE that is its update's frames over the time since the update before; with A2C and
/// PPO, whose episodes run across updates, the frames of the episodes that ended, which average
/// out to the emulators' rate. A group ends where `wall_clock_s` changes, so the same rows
/// give the same values, live or read back from `metrics.csv`.
#[derive(Debug, Clone)]
pub struct FrameRate {
    /// `wall_clock_s` of the previous group (0 before the first).
    before: f64,
    /// (total frames, episode frames, wall_clock_s) of each row of the open group.
    pending: Vec<(u64, u64, f64)>,
}

impl FrameRate {
    /// After `before` seconds of training (the last kept row's `wall_clock_s`).
    pub fn new(before: f64) -> Self {
        Self {
            before,
            pending: Vec::new(),
        }
    }

    /// Takes the next row; returns (total frames, frames/s, wall_clock_s) for each row of the
    /// group that it shows to be complete (the one before it, if its time differs).
    pub fn push(&mut self, row: &EpisodeRecord) -> Vec<(u64, f64, f64)> {
        let done = match self.pending.last() {
            Some(&(_, _, wall)) if wall != row.wall_clock_s => self.finish(),
            _ => Vec::new(),
        };
        self.pending
            .push((row.total_frames, row.episode_frames, row.wall_clock_s));
        done
    }

    /// The rows taken since the last completed group, as a group (called once an update's
    /// rows are all in: at a checkpoint, and after the last row).
    pub fn finish(&mut self) -> Vec<(u64, f64, f64)> {
        let Some(&(_, _, end)) = self.pending.last() else {
            return Vec::new();
        };
        let frames: u64 = self.pending.iter().map(|&(_, f, _)| f).sum();
        let seconds = end - self.before;
        let rate = if seconds > 0.0 {
            frames as f64 / seconds
        } else {
            0.0
        };
        self.before = end;
        self.pending
            .drain(..)
            .map(|(total_frames, _, wall)| (total_frames, rate, wall))
            .collect()
    }
}

/// An event file being written, through a buffer.
pub struct EventWriter {
    out: BufWriter<File>,
    path: PathBuf,
}

impl EventWriter {
    /// Creates (or truncates) the file at `path` and writes its file-version event.
    pub fn create(path: &Path) -> Result<Self> {
        let file =
            File::create(path).with_context(|| format!("could not write {}", path.display()))?;
        let mut writer = Self {
            out: BufWriter::with_capacity(1 << 16, file),
            path: path.to_path_buf(),
        };
        writer.write(&file_version_event(unix_now()))?;
        Ok(writer)
    }

    /// Appends a scalar point.
    pub fn scalar(&mut self, wall_time: f64, step: u64, tag: &str, value: f32) -> Result<()> {
        self.write(&scalar_event(wall_time, step as i64, tag, value))
    }

    fn write(&mut self, event: &[u8]) -> Result<()> {
        self.out
            .write_all(&record(event))
            .with_context(|| format!("could not write {}", self.path.display()))
    }

    /// Makes the points written so far durable.
    pub fn sync(&mut self) -> Result<()> {
        self.out
            .flush()
            .and_then(|()| self.out.get_ref().sync_data())
            .with_context(|| format!("could not write {}", self.path.display()))
    }
}

/// The event file of a training run: the points of its CSV logs, then live ones.
pub struct RunEvents {
    writer: EventWriter,
    /// Unix time at which the run's training time (`wall_clock_s`) was 0, taken as if it had
    /// trained without pause until now: an event's wall time is this plus its row's
    /// `wall_clock_s`, so TensorBoard's relative axis shows training time.
    start: f64,
    rate: FrameRate,
}

impl RunEvents {
    /// Starts the run's event file from its rows of `metrics.csv` and `evaluations.csv` up to
    /// the episodes of `counters`, and of `updates.csv` up to its updates (what a run that
    /// starts or resumes has kept, its logs already cut back to its checkpoint), then removes
    /// its older event files (those it wrote: see [`own_event_files`]).
    pub fn open(run: &RunDir, counters: &Counters) -> Result<Self> {
        let (episodes, elapsed_s) = (counters.episodes, counters.elapsed_s);
        let dir = run.path();
        let older = own_event_files(dir)?;
        let others: Vec<String> = event_files(dir)?
            .iter()
            .filter(|p| !older.contains(p))
            .map(|p| p.display().to_string())
            .collect();
        if !others.is_empty() {
            // Most likely an earlier version's file (before OWN_SUFFIX): left, as any other.
            eprintln!(
                "note: left in place {} (not named as this program names its event files, so \
                 not replaced): TensorBoard shows its points beside the run's; delete it if it \
                 is an older copy of them",
                others.join(", ")
            );
        }
        let metrics: Vec<EpisodeRecord> = read_if_there(&run.metrics())?;
        let evaluations: Vec<EvaluationRecord> = read_if_there(&run.evaluations())?;
        let updates: Vec<UpdateRecord> = read_if_there(&run.updates())?;

        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default();
        let name = format!("{FILE_PREFIX}{}.{}{OWN_SUFFIX}", now.as_secs(), host_name());
        let path = dir.join(name);
        let partial = dir.join(PARTIAL_FILE);
        let mut events = Self {
            writer: EventWriter::create(&partial)?,
            start: now.as_secs_f64() - elapsed_s,
            rate: FrameRate::new(0.0),
        };
        let mut evaluations = evaluations
            .iter()
            .filter(|e| e.episode <= episodes)
            .peekable();
        for row in metrics.iter().filter(|r| r.episode <= episodes) {
            while let Some(e) = evaluations.next_if(|e| e.episode < row.episode) {
                events.evaluation(e)?;
            }
            events.episode(row)?;
        }
        for e in evaluations {
            events.evaluation(e)?;
        }
        for u in updates.iter().filter(|u| u.update <= counters.updates) {
            events.update(u)?;
        }
        events.finish_rate()?;
        events.writer.sync()?;
        events.writer.path = path.clone();
        std::fs::rename(&partial, &path)
            .with_context(|| format!("could not write {}", path.display()))?;
        // The new file is in place (replacing one of the same name, if any): the older ones go.
        for old in older.iter().filter(|p| **p != path) {
            std::fs::remove_file(old)
                .with_context(|| format!("could not remove {}", old.display()))?;
        }
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(events)
    }

    /// The event file's path.
    pub fn path(&self) -> &Path {
        &self.writer.path
    }

    /// The points of an episode's row of `metrics.csv`.
    pub fn episode(&mut self, row: &EpisodeRecord) -> Result<()> {
        let wall = self.start + row.wall_clock_s;
        let step = row.total_frames;
        self.writer
            .scalar(wall, step, "episode/total_reward", row.total_reward)?;
        self.writer.scalar(wall, step, "episode/loss", row.loss)?;
        self.writer
            .scalar(wall, step, "episode/steps", row.steps as f32)?;
        self.writer
            .scalar(wall, step, "episode/episodes", row.episode as f32)?;
        for (total_frames, rate, wall_clock_s) in self.rate.push(row) {
            self.frame_rate(total_frames, rate, wall_clock_s)?;
        }
        Ok(())
    }

    /// The points of an evaluation's row of `evaluations.csv`.
    pub fn evaluation(&mut self, row: &EvaluationRecord) -> Result<()> {
        let wall = self.start + row.wall_clock_s;
        let tag = |what: &str| format!("eval/{}/{what}", row.actions);
        let step = row.total_frames;
        self.writer
            .scalar(wall, step, &tag("win_rate"), row.win_rate as f32)?;
        self.writer
            .scalar(wall, step, &tag("score"), row.mean_score as f32)?;
        self.writer
            .scalar(wall, step, &tag("episodes"), row.episode as f32)
    }

    /// The points of an update's row of `updates.csv` (A2C and PPO).
    pub fn update(&mut self, row: &UpdateRecord) -> Result<()> {
        let wall = self.start + row.wall_clock_s;
        for (tag, value) in [
            ("update/policy_loss", row.policy_loss),
            ("update/value_loss", row.value_loss),
            ("update/entropy", row.entropy),
            ("update/approx_kl", row.approx_kl),
            ("update/clip_fraction", row.clip_fraction),
            ("update/explained_variance", row.explained_variance),
            ("update/learning_rate", row.learning_rate as f32),
            ("update/grad_norm", row.grad_norm as f32),
            ("update/updates", row.update as f32),
            ("update/episodes", row.episodes as f32),
        ] {
            self.writer.scalar(wall, row.total_frames, tag, value)?;
        }
        Ok(())
    }

    fn frame_rate(&mut self, total_frames: u64, rate: f64, wall_clock_s: f64) -> Result<()> {
        self.writer.scalar(
            self.start + wall_clock_s,
            total_frames,
            "episode/frames_per_s",
            rate as f32,
        )
    }

    fn finish_rate(&mut self) -> Result<()> {
        for (total_frames, rate, wall_clock_s) in self.rate.finish() {
            self.frame_rate(total_frames, rate, wall_clock_s)?;
        }
        Ok(())
    }

    /// Writes out what is buffered and makes it durable (called when the CSV logs are synced).
    pub fn sync(&mut self) -> Result<()> {
        self.finish_rate()?;
        self.writer.sync()
    }
}

/// The rows of a CSV log; none if there is no such file.
fn read_if_there<T: CsvRow>(path: &Path) -> Result<Vec<T>> {
    if path.exists() {
        read_rows(path)
    } else {
        Ok(Vec::new())
    }
}

/// The event files in `dir` that this program wrote (their names end in [`OWN_SUFFIX`]), by
/// name.
pub fn own_event_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = event_files(dir)?;
    files.retain(|p| p.to_string_lossy().ends_with(OWN_SUFFIX));
    Ok(files)
}

/// The event files in `dir`, whoever wrote them, by name.
pub fn event_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(files),
        Err(e) => return Err(e).with_context(|| format!("could not list {}", dir.display())),
    };
    for entry in entries {
        let entry = entry.with_context(|| format!("could not list {}", dir.display()))?;
        if entry.file_name().to_string_lossy().starts_with(FILE_PREFIX) {
            files.push(entry.path());
        }
    }
    files.sort();
    Ok(files)
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// This machine's name, as it goes into event file names.
fn host_name() -> String {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .or_else(|| std::env::var("COMPUTERNAME").ok())
        .unwrap_or_default();
    let name: String = name
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    if name.is_empty() {
        "localhost".into()
    } else {
        name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_event_file_replaces_only_the_files_this_program_wrote() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        // Another tool's file (PyTorch's SummaryWriter names them so), and one that only
        // starts like ours.
        let foreign = [
            "events.out.tfevents.1700000000.host.4242.0",
            "events.out.tfevents.1700000000.host.pixel-perfect.v2",
        ];
        for name in foreign {
            std::fs::write(dir.path().join(name), name.as_bytes()).unwrap();
        }
        let first = RunEvents::open(&run, &Counters::default()).unwrap();
        let first = first.path().to_path_buf();
        assert!(first.to_string_lossy().ends_with(OWN_SUFFIX), "{first:?}");
        // A second start (a resume) writes a file of a later second, or the same name.
        std::thread::sleep(std::time::Duration::from_millis(1100));
        let second = RunEvents::open(&run, &Counters::default()).unwrap();
        assert_eq!(own_event_files(dir.path()).unwrap(), [second.path()]);
        assert_ne!(first, second.path(), "the test needs two names");
        assert!(!first.exists());
        for name in foreign {
            let kept = std::fs::read(dir.path().join(name)).unwrap();
            assert_eq!(kept, name.as_bytes(), "{name}");
        }
        assert_eq!(event_files(dir.path()).unwrap().len(), 3);
    }

    #[test]
    fn crc32c_and_its_mask() {
        // The CRC catalogue's check value of CRC-32C (Castagnoli).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        // Rotated right by 15: 0x2507c60d; plus 0xa282ead8 (mod 2^32).
        assert_eq!(masked_crc32c(b"123456789"), 0xc78a_b0e5);
    }

    #[test]
    fn varints() {
        let encode = |v: u64| {
            let mut out = Vec::new();
            proto::varint(&mut out, v);
            out
        };
        assert_eq!(encode(0), [0x00]);
        assert_eq!(encode(1), [0x01]);
        assert_eq!(encode(127), [0x7f]);
        assert_eq!(encode(300), [0xac, 0x02]);
        assert_eq!(encode(u64::MAX).len(), 10);
    }

    #[test]
    fn the_file_version_event_framed() {
        let event = file_version_event(1.5);
        #[rustfmt::skip]
        let expected_event = [
            0x09, 0, 0, 0, 0, 0, 0, 0xf8, 0x3f,  // field 1 (fixed64): 1.5
            0x1a, 0x0d,                          // field 3 (bytes), 13 long
            b'b', b'r', b'a', b'i', b'n', b'.', b'E', b'v', b'e', b'n', b't', b':', b'2',
        ];
        assert_eq!(event, expected_event);
        let framed = record(&event);
        assert_eq!(framed.len(), 8 + 4 + 24 + 4);
        assert_eq!(framed[..8], [24, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(framed[8..12], masked_crc32c(&framed[..8]).to_le_bytes());
        assert_eq!(framed[8..12], [0xa3, 0x7f, 0x4b, 0x22]);
        assert_eq!(framed[12..36], expected_event);
        assert_eq!(framed[36..], [0x2a, 0x28, 0x64, 0x6c]);
    }

    #[test]
    fn a_scalar_event_framed() {
        let event = scalar_event(2.0, 300, "episode/loss", -0.5);
        #[rustfmt::skip]
        let mut expected: Vec<u8> = vec![
            0x09, 0, 0, 0, 0, 0, 0, 0, 0x40,     // wall_time 2.0
            0x10, 0xac, 0x02,                    // step 300
            0x2a, 0x15,                          // summary, 21 long
            0x0a, 0x13,                          //   value, 19 long
            0x0a, 0x0c,                          //     tag, 12 long
        ];
        expected.extend_from_slice(b"episode/loss");
        expected.extend_from_slice(&[0x15, 0, 0, 0, 0xbf]); // simple_value -0.5
        assert_eq!(event, expected);
        let framed = record(&event);
        assert_eq!(
            framed[..12],
            [35, 0, 0, 0, 0, 0, 0, 0, 0xb0, 0x9f, 0x77, 0x43]
        );
        assert_eq!(framed[12..47], expected[..]);
        assert_eq!(framed[47..], [0xdd, 0x49, 0x85, 0x28]);
    }

    fn row(episode: u64, frames: u64, wall: f64) -> EpisodeRecord {
        EpisodeRecord {
            episode,
            steps: frames / 4,
            episode_frames: frames,
            // Distinct from the episode number, which the frame rate's points are not stepped by.
            total_frames: 1000 * episode,
            total_reward: 0.0,
            mean_reward_per_step: 0.0,
            loss: 0.0,
            agent_points: 0,
            computer_points: 0,
            wall_clock_s: wall,
        }
    }

    #[test]
    fn frame_rates_per_update() {
        let mut one = FrameRate::new(0.0);
        assert!(one.push(&row(1, 100, 2.0)).is_empty());
        assert_eq!(one.push(&row(2, 300, 5.0)), [(1000, 50.0, 2.0)]);
        assert_eq!(one.finish(), [(2000, 100.0, 5.0)]);
        assert!(one.finish().is_empty());

        // Two ended in one update: its 400 frames over its 4 seconds, for both.
        let mut two = FrameRate::new(1.0);
        assert!(two.push(&row(3, 100, 5.0)).is_empty());
        assert!(two.push(&row(4, 300, 5.0)).is_empty());
        assert_eq!(
            two.push(&row(5, 60, 6.0)),
            [(3000, 100.0, 5.0), (4000, 100.0, 5.0)]
        );
        // Then three (PPO's emulators end episodes in any number per update), then the last.
        for e in 6..=7 {
            assert!(two.push(&row(e, 60, 6.0)).is_empty());
        }
        assert_eq!(
            two.push(&row(8, 10, 8.0)),
            [(5000, 180.0, 6.0), (6000, 180.0, 6.0), (7000, 180.0, 6.0)]
        );
        assert_eq!(two.finish(), [(8000, 5.0, 8.0)]);
    }
}
