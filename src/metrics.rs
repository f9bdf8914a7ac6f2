//! The per-episode metrics file: a CSV row per episode, appended and flushed as it happens.

use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// One row of `metrics.csv`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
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

/// A row type of a per-run CSV log, in episode order.
pub trait CsvRow: Serialize + serde::de::DeserializeOwned {
    const HEADER: &'static [&'static str];
    /// The episode the row belongs to (rows past a checkpoint's episode are dropped on resume).
    fn episode(&self) -> u64;
}

impl CsvRow for EpisodeRecord {
    const HEADER: &'static [&'static str] = &HEADER;
    fn episode(&self) -> u64 {
        self.episode
    }
}

/// One evaluation during training, a row of `evaluations.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "StoredEvaluation")]
pub struct EvaluationRecord {
    /// Episodes trained when it was made.
    pub episode: u64,
    pub total_frames: u64,
    pub wall_clock_s: f64,
    /// "sampled" (as the paper evaluates) or "greedy".
    pub actions: String,
    pub games: u64,
    pub wins: u64,
    pub losses: u64,
    pub win_rate: f64,
    pub mean_points_for: f64,
    pub mean_points_against: f64,
    /// Points for minus points against, averaged over the games.
    pub mean_score: f64,
    /// Its 95% Student-t interval ([`crate::eval::mean_score`]); empty in the rows of files
    /// written before the interval was recorded.
    pub mean_score_low: Option<f64>,
    pub mean_score_high: Option<f64>,
}

/// A row of `evaluations.csv` as read: files written before the score was recorded lack its
/// three columns, and their rows get the score from the mean points (the interval needs the
/// games' own scores, which were not kept).
#[derive(Deserialize)]
struct StoredEvaluation {
    episode: u64,
    total_frames: u64,
    wall_clock_s: f64,
    actions: String,
    games: u64,
    wins: u64,
    losses: u64,
    win_rate: f64,
    mean_points_for: f64,
    mean_points_against: f64,
    #[serde(default)]
    mean_score: Option<f64>,
    #[serde(default)]
    mean_score_low: Option<f64>,
    #[serde(default)]
    mean_score_high: Option<f64>,
}

impl From<StoredEvaluation> for EvaluationRecord {
    fn from(row: StoredEvaluation) -> Self {
        Self {
            mean_score: row
                .mean_score
                .unwrap_or(row.mean_points_for - row.mean_points_against),
            episode: row.episode,
            total_frames: row.total_frames,
            wall_clock_s: row.wall_clock_s,
            actions: row.actions,
            games: row.games,
            wins: row.wins,
            losses: row.losses,
            win_rate: row.win_rate,
            mean_points_for: row.mean_points_for,
            mean_points_against: row.mean_points_against,
            mean_score_low: row.mean_score_low,
            mean_score_high: row.mean_score_high,
        }
    }
}

impl CsvRow for EvaluationRecord {
    const HEADER: &'static [&'static str] = &[
        "episode",
        "total_frames",
        "wall_clock_s",
        "actions",
        "games",
        "wins",
        "losses",
        "win_rate",
        "mean_points_for",
        "mean_points_against",
        "mean_score",
        "mean_score_low",
        "mean_score_high",
    ];
    fn episode(&self) -> u64 {
        self.episode
    }
}

/// One update of A2C or PPO, a row of `updates.csv`. The losses, the entropy and the
/// approximate KL are those of the update's last minibatch, the clip fraction the mean over
/// all its minibatches (as CleanRL logs them).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateRecord {
    /// 1-based update number.
    pub update: u64,
    /// Episodes completed by the end of its rollout.
    pub episodes: u64,
    /// Emulator frames of those episodes.
    pub total_frames: u64,
    pub wall_clock_s: f64,
    /// The learning rate of its steps (annealed).
    pub learning_rate: f64,
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    /// Mean over the minibatch of (ratio - 1) - log ratio.
    pub approx_kl: f32,
    /// Fraction of the steps whose ratio left [1 - clip, 1 + clip].
    pub clip_fraction: f32,
    /// 1 - Var(returns - values) / Var(returns) over the rollout (NaN when the returns do not
    /// vary).
    pub explained_variance: f32,
    /// Epochs made (fewer than `update_epochs` when the KL target stopped them).
    pub epochs: u64,
    /// The gradient's norm before clipping, at the last minibatch.
    pub grad_norm: f64,
}

impl CsvRow for UpdateRecord {
    const HEADER: &'static [&'static str] = &[
        "update",
        "episodes",
        "total_frames",
        "wall_clock_s",
        "learning_rate",
        "policy_loss",
        "value_loss",
        "entropy",
        "approx_kl",
        "clip_fraction",
        "explained_variance",
        "epochs",
        "grad_norm",
    ];
    fn episode(&self) -> u64 {
        self.update
    }
}

/// Reads the complete, valid rows of a metrics file. A torn or garbled last row is ignored,
/// as a crash mid-write can leave one; so is a last row without its line end, even one that
/// parses (a number cut short is still a number): every row is written whole, line end
/// included. A damaged row with rows after it is an error naming its line, as no crash leaves
/// one.
pub fn read_metrics(path: &Path) -> Result<Vec<EpisodeRecord>> {
    read_rows(path)
}

/// Reads the complete, valid rows of a CSV log (see [`read_metrics`]).
pub fn read_rows<T: CsvRow>(path: &Path) -> Result<Vec<T>> {
    let text = std::fs::read(path)
        .with_context(|| format!("could not read the metrics file {}", path.display()))?;
    let whole = text
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |end| end + 1);
    let mut reader = csv::Reader::from_reader(&text[..whole]);
    let mut rows = Vec::new();
    let mut damaged: Option<(u64, String)> = None;
    for row in reader.deserialize() {
        if let Some((line, problem)) = &damaged {
            anyhow::bail!(
                "{}, line {line}: the row is damaged ({problem}) and rows follow it; restore the \
                 file, or start the run over with --force",
                path.display()
            );
        }
        match row {
            Ok(row) => rows.push(row),
            Err(e) => {
                let line = e.position().map_or(0, |p| p.line());
                damaged = Some((line, e.to_string()));
            }
        }
    }
    Ok(rows)
}

/// Appends rows to a CSV log, flushing each so that a crash loses at most the row being written.
pub struct CsvLog<T> {
    writer: csv::Writer<File>,
    path: PathBuf,
    rows: std::marker::PhantomData<T>,
}

/// The per-episode metrics log.
pub type MetricsWriter = CsvLog<EpisodeRecord>;

impl<T: CsvRow> CsvLog<T> {
    /// Opens `path` for appending after its rows of episodes up to `keep`, dropping any rows
    /// past them (episodes after the checkpoint a run resumes from are played again).
    pub fn open(path: &Path, keep: u64) -> Result<Self> {
        let existing: Vec<T> = if path.exists() {
            read_rows(path)?
        } else {
            Vec::new()
        };
        let kept: Vec<T> = existing
            .into_iter()
            .filter(|r| r.episode() <= keep)
            .collect();
        Self::rewrite(path, &kept)
    }

    /// As [`CsvLog::open`], for a log that must hold a row for every episode up to `keep`.
    pub fn open_complete(path: &Path, keep: u64) -> Result<Self> {
        let existing: Vec<T> = if path.exists() {
            read_rows(path)?
        } else {
            Vec::new()
        };
        if (existing.len() as u64) < keep {
            anyhow::bail!(
                "{} has {} complete rows but the checkpoint is at episode {keep}: the file was \
                 damaged; restore it or start over with --force",
                path.display(),
                existing.len()
            );
        }
        let kept: Vec<T> = existing.into_iter().take(keep as usize).collect();
        Self::rewrite(path, &kept)
    }

    fn rewrite(path: &Path, kept: &[T]) -> Result<Self> {
        // Rewrite through a temporary file so that the old rows survive a crash here.
        let tmp = path.with_extension("csv.partial");
        {
            let mut writer = csv::Writer::from_path(&tmp)
                .with_context(|| format!("could not write {}", tmp.display()))?;
            if kept.is_empty() {
                writer.write_record(T::HEADER)?;
            }
            for row in kept {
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
            rows: std::marker::PhantomData,
        })
    }

    pub fn append(&mut self, row: &T) -> Result<()> {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// `evaluations.csv` as runs wrote it before the score was recorded.
    const OLDER_EVALUATIONS: &str = "episode,total_frames,wall_clock_s,actions,games,wins,losses,win_rate,mean_points_for,mean_points_against
10,4000,1.5,sampled,4,1,3,0.25,12.5,20.25
10,4000,1.5,greedy,4,0,4,0.0,3.0,21.0
20,8000,3.0,sampled,4,2,2,0.5,18.0,17.5
";

    fn evaluation(episode: u64) -> EvaluationRecord {
        EvaluationRecord {
            episode,
            total_frames: 400 * episode,
            wall_clock_s: 0.15 * episode as f64,
            actions: "sampled".into(),
            games: 2,
            wins: 1,
            losses: 1,
            win_rate: 0.5,
            mean_points_for: 20.5,
            mean_points_against: 15.0,
            mean_score: 5.5,
            mean_score_low: Some(-8.5),
            mean_score_high: Some(19.5),
        }
    }

    #[test]
    fn older_evaluations_are_read_with_their_score_and_resumed_with_the_new_columns() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("evaluations.csv");
        std::fs::write(&path, OLDER_EVALUATIONS).unwrap();
        let rows: Vec<EvaluationRecord> = read_rows(&path).unwrap();
        assert_eq!(rows.len(), 3);
        // The score from the mean points; no interval, the games' scores were not kept.
        let scores: Vec<f64> = rows.iter().map(|r| r.mean_score).collect();
        assert_eq!(scores, [12.5 - 20.25, -18.0, 0.5]);
        assert!(rows
            .iter()
            .all(|r| r.mean_score_low.is_none() && r.mean_score_high.is_none()));

        // Resumed at episode 15: the older rows up to it are kept, with their score written
        // out, under the new header, and a new row has every column.
        let mut log = CsvLog::<EvaluationRecord>::open(&path, 15).unwrap();
        log.append(&evaluation(20)).unwrap();
        log.sync().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], EvaluationRecord::HEADER.join(","), "{text}");
        assert_eq!(
            lines[1], "10,4000,1.5,sampled,4,1,3,0.25,12.5,20.25,-7.75,,",
            "{text}"
        );
        assert_eq!(lines.len(), 4, "{text}");
        let rows: Vec<EvaluationRecord> = read_rows(&path).unwrap();
        assert_eq!(rows[0].mean_score, -7.75);
        assert_eq!(rows[1].mean_score, -18.0);
        assert_eq!(rows[2], evaluation(20));
    }

    #[test]
    fn a_torn_last_row_is_dropped_and_a_damaged_row_before_others_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("evaluations.csv");
        let lines: Vec<&str> = OLDER_EVALUATIONS.lines().collect();
        // The last row cut short, as a crash mid-write leaves it.
        let torn = format!("{}\n{}\n{}\n20,80", lines[0], lines[1], lines[2]);
        std::fs::write(&path, torn).unwrap();
        assert_eq!(read_rows::<EvaluationRecord>(&path).unwrap().len(), 2);
        // Cut short where what is left still parses (a row of episode 20 whose last column,
        // 17.5, lost its 5): without its line end it is torn all the same.
        let parses = format!("{}\n{}\n{}\n{}", lines[0], lines[1], lines[2], lines[3]);
        let parses = parses.strip_suffix(".5").unwrap().to_string() + ".";
        std::fs::write(&path, &parses).unwrap();
        assert_eq!(read_rows::<EvaluationRecord>(&path).unwrap().len(), 2);
        std::fs::write(&path, parses.replace("17.", "17")).unwrap();
        assert_eq!(read_rows::<EvaluationRecord>(&path).unwrap().len(), 2);
        std::fs::write(&path, OLDER_EVALUATIONS).unwrap();
        assert_eq!(read_rows::<EvaluationRecord>(&path).unwrap().len(), 3);
        // The same row damaged in the middle of the file.
        let damaged = format!("{}\n{}\n10,40\n{}\n", lines[0], lines[1], lines[3]);
        std::fs::write(&path, damaged).unwrap();
        let error = read_rows::<EvaluationRecord>(&path)
            .unwrap_err()
            .to_string();
        assert!(error.contains("evaluations.csv, line 3"), "{error}");
        assert!(error.contains("rows follow it"), "{error}");
    }

    #[test]
    fn a_new_evaluations_file_has_the_score_and_its_interval() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("evaluations.csv");
        let mut log = CsvLog::<EvaluationRecord>::open(&path, 0).unwrap();
        log.append(&evaluation(5)).unwrap();
        log.sync().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.starts_with(
                "episode,total_frames,wall_clock_s,actions,games,wins,losses,win_rate,\
                 mean_points_for,mean_points_against,mean_score,mean_score_low,mean_score_high\n"
            ),
            "{text}"
        );
        assert!(text.ends_with(",20.5,15.0,5.5,-8.5,19.5\n"), "{text}");
        assert_eq!(
            read_rows::<EvaluationRecord>(&path).unwrap(),
            [evaluation(5)]
        );
    }
}
