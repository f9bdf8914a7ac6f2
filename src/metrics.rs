//! The per-episode metrics file: a CSV row per episode, appended and flushed as it happens.

use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// One row of `metrics.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// 1-based episode number.
    pub episode: u64,
    pub steps: u64,
    /// Emulator frames of this episode.
    pub episode_frames: u64,
    /// Emulator frames of the run so far, this episode included.
    pub total_frames: u64,
    pub total_reward: f32,
    pub mean_reward_per_step: f32,
    pub loss: f32,
    pub agent_points: u32,
    pub computer_points: u32,
    /// Training time of the run so far, in seconds (resumed runs continue the count).
    pub wall_clock_s: f64,
}

/// Reads the complete, valid rows of a metrics file. A torn or garbled row and everything
/// after it are ignored, as a crash mid-write can leave one at the end.
pub fn read_metrics(path: &Path) -> Result<Vec<EpisodeRecord>> {
    let mut reader = csv::Reader::from_path(path)
        .with_context(|| format!("could not read the metrics file {}", path.display()))?;
    let mut rows = Vec::new();
    for row in reader.deserialize() {
        match row {
            Ok(row) => rows.push(row),
            Err(_) => break,
        }
    }
    Ok(rows)
}

/// Appends rows to `metrics.csv`, flushing each so that a crash loses at most the row being written.
pub struct MetricsWriter {
    writer: csv::Writer<File>,
    path: PathBuf,
}

impl MetricsWriter {
    /// Opens `path` for appending after its first `keep` rows, dropping any rows past them
    /// (episodes after the checkpoint a run resumes from are played again).
    pub fn open(path: &Path, keep: u64) -> Result<Self> {
        let existing = if path.exists() {
            read_metrics(path)?
        } else {
            Vec::new()
        };
        let kept: Vec<_> = existing.into_iter().take(keep as usize).collect();
        // Rewrite through a temporary file so that the old rows survive a crash here.
        let tmp = path.with_extension("csv.partial");
        {
            let mut writer = csv::Writer::from_path(&tmp)
                .with_context(|| format!("could not write {}", tmp.display()))?;
            if kept.is_empty() {
                writer.write_record(HEADER)?;
            }
            for row in &kept {
                writer.serialize(row)?;
            }
            writer.flush()?;
            writer.get_ref().sync_all()?;
        }
        std::fs::rename(&tmp, path)
            .with_context(|| format!("could not write {}", path.display()))?;
        let file = OpenOptions::new()
            .append(true)
            .open(path)
            .with_context(|| format!("could not open {}", path.display()))?;
        let writer = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(file);
        Ok(Self {
            writer,
            path: path.to_path_buf(),
        })
    }

    pub fn append(&mut self, row: &EpisodeRecord) -> Result<()> {
        self.writer
            .serialize(row)
            .and_then(|()| Ok(self.writer.flush()?))
            .with_context(|| format!("could not append to {}", self.path.display()))
    }

    /// Makes the rows written so far durable (called at checkpoints).
    pub fn sync(&mut self) -> Result<()> {
        self.writer.flush()?;
        self.writer.get_ref().sync_data()?;
        Ok(())
    }
}

const HEADER: [&str; 10] = [
    "episode",
    "steps",
    "episode_frames",
    "total_frames",
    "total_reward",
    "mean_reward_per_step",
    "loss",
    "agent_points",
    "computer_points",
    "wall_clock_s",
];
