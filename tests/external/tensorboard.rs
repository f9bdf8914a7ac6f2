//! The TensorBoard event files a run writes, read back with TensorBoard's own reader (the
//! Python `tensorboard` package): a point per episode and per evaluation, equal to the rows of
//! `metrics.csv` and `evaluations.csv` (stepped by emulator frames), a point per PPO update equal to its row of
//! `updates.csv`, and exactly one per episode and update after a resume that replayed some.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use crate::common::{train_in, Lights};
use libtest_mimic::{Completion, Trial};
use pixel_perfect::config::{Algorithm, TrainingConfig};
use pixel_perfect::metrics::{
    read_metrics, read_rows, EpisodeRecord, EvaluationRecord, UpdateRecord,
};
use pixel_perfect::run_dir::StartMode;
use pixel_perfect::tensorboard::event_files;
use pong_env::Pong;

/// A point of a scalar: step, value, wall time.
type Point = (u64, f64, f64);

const READER: &str = r#"
import json, sys
try:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
except ImportError as e:
    print(e, file=sys.stderr)
    sys.exit(3)
acc = EventAccumulator(sys.argv[1], size_guidance={"scalars": 0})
acc.Reload()
print(json.dumps({tag: [[s.step, s.value, s.wall_time] for s in acc.Scalars(tag)]
                  for tag in acc.Tags()["scalars"]}))
"#;

/// The tests of this file, each reported as ignored (with the reason) where Python's
/// `tensorboard` package is missing, and failed there with `PIXEL_PERFECT_REQUIRE_TENSORBOARD`.
pub fn trials() -> Vec<Trial> {
    let tests: [(&str, fn()); 6] = [
        (
            "each_episode_is_a_point_of_each_tag_equal_to_its_metrics_row",
            each_episode_is_a_point_of_each_tag_equal_to_its_metrics_row,
        ),
        (
            "evaluations_during_training_are_points_too",
            evaluations_during_training_are_points_too,
        ),
        (
            "a_resumed_run_has_exactly_one_point_per_episode",
            a_resumed_run_has_exactly_one_point_per_episode,
        ),
        (
            "a_run_started_over_keeps_no_point_of_the_old_one",
            a_run_started_over_keeps_no_point_of_the_old_one,
        ),
        (
            "ppo_updates_are_points_too_once_each_after_a_resume",
            ppo_updates_are_points_too_once_each_after_a_resume,
        ),
        (
            "a_run_killed_while_its_event_file_is_open_resumes_to_one_point_per_episode",
            a_run_killed_while_its_event_file_is_open_resumes_to_one_point_per_episode,
        ),
    ];
    tests
        .into_iter()
        .map(|(name, test)| {
            Trial::ignorable_test(
                format!("tensorboard::{name}"),
                move || match reader_missing() {
                    None => {
                        test();
                        Ok(Completion::Completed)
                    }
                    Some(why) => crate::missing("PIXEL_PERFECT_REQUIRE_TENSORBOARD", why),
                },
            )
        })
        .collect()
}

/// Why TensorBoard's reader cannot run here, if it cannot.
fn reader_missing() -> Option<String> {
    let python = python();
    let check = Command::new(&python)
        .args(["-c", "import tensorboard"])
        .output();
    match check {
        Ok(output) if output.status.success() => None,
        Ok(output) => Some(format!(
            "{python} has no tensorboard module ({}): {}",
            String::from_utf8_lossy(&output.stderr)
                .trim()
                .lines()
                .last()
                .unwrap_or(""),
            install_hint(&python)
        )),
        Err(e) => Some(format!(
            "could not run {python} ({e}): {}",
            install_hint(&python)
        )),
    }
}

fn python() -> String {
    std::env::var("TENSORBOARD_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn install_hint(python: &str) -> String {
    format!(
        "these tests read event files with TensorBoard's own reader, the Python `tensorboard` \
         package: install it with `{python} -m pip install tensorboard` (or set \
         TENSORBOARD_PYTHON to a Python that has it; .ci/run installs it)"
    )
}

/// The scalars TensorBoard reads from the run directory `dir`, by tag.
fn scalars(dir: &Path) -> BTreeMap<String, Vec<Point>> {
    let python = python();
    let install = install_hint(&python);
    let output = Command::new(&python)
        .arg("-c")
        .arg(READER)
        .arg(dir)
        .output()
        .unwrap_or_else(|e| panic!("could not run {python} ({e}): {install}"));
    let stderr = String::from_utf8_lossy(&output.stderr);
    match output.status.code() {
        Some(0) => {}
        Some(3) => panic!(
            "{python} has no tensorboard module ({}): {install}",
            stderr.trim()
        ),
        _ => panic!("TensorBoard's reader failed on {}: {stderr}", dir.display()),
    }
    serde_json::from_slice(&output.stdout).expect("the reader's JSON")
}

const EPISODE_TAGS: [&str; 5] = [
    "episode/episodes",
    "episode/frames_per_s",
    "episode/loss",
    "episode/steps",
    "episode/total_reward",
];

/// Frames per second of training time for each row, worked out here again from where each
/// update's episodes end (`ends`: the episodes played after each update, as `updates.csv`
/// counts them): the episodes that ended in an update share their frames over the time since
/// the last update before it in which episodes ended.
fn frame_rates(rows: &[EpisodeRecord], ends: &[u64]) -> Vec<f64> {
    let mut rates = Vec::new();
    let (mut before, mut from) = (0.0, 0);
    for &end in ends {
        let update = &rows[from..end as usize];
        if update.is_empty() {
            continue;
        }
        let frames: u64 = update.iter().map(|r| r.episode_frames).sum();
        let wall = update.last().unwrap().wall_clock_s;
        rates.extend(update.iter().map(|_| frames as f64 / (wall - before)));
        (before, from) = (wall, end as usize);
    }
    assert_eq!(from, rows.len(), "every episode is in an update");
    rates
}

/// Where REINFORCE's updates of `per_update` episodes end, in a run of `episodes`.
fn reinforce_ends(episodes: u64, per_update: usize) -> Vec<u64> {
    let mut ends: Vec<u64> = (per_update as u64..=episodes).step_by(per_update).collect();
    if ends.last() != Some(&episodes) {
        ends.push(episodes);
    }
    ends
}

/// Where A2C's and PPO's updates end, from `updates.csv`.
fn update_ends(dir: &Path) -> Vec<u64> {
    let rows: Vec<UpdateRecord> = read_rows(&dir.join("updates.csv")).unwrap();
    rows.iter().map(|r| r.episodes).collect()
}

/// Every episode tag has exactly one point per row of `metrics.csv`, in order, of its value.
fn assert_episode_points(
    dir: &Path,
    tags: &BTreeMap<String, Vec<Point>>,
    ends: Option<&[u64]>,
) -> Vec<EpisodeRecord> {
    let rows = read_metrics(&dir.join("metrics.csv")).unwrap();
    let ends = match ends {
        Some(ends) => ends.to_vec(),
        None => reinforce_ends(rows.len() as u64, 1),
    };
    let rates = frame_rates(&rows, &ends);
    let expected = |tag: &str, r: &EpisodeRecord, i: usize| match tag {
        "episode/total_reward" => r.total_reward,
        "episode/loss" => r.loss,
        "episode/steps" => r.steps as f32,
        "episode/frames_per_s" => rates[i] as f32,
        "episode/episodes" => r.episode as f32,
        _ => unreachable!(),
    };
    for tag in EPISODE_TAGS {
        let points = tags
            .get(tag)
            .unwrap_or_else(|| panic!("no {tag} points; tags: {:?}", tag_names(tags)));
        // Stepped by emulator frames, as the field's tools step their charts.
        let steps: Vec<u64> = points.iter().map(|p| p.0).collect();
        let frames: Vec<u64> = rows.iter().map(|r| r.total_frames).collect();
        assert_eq!(steps, frames, "{tag}: one point per episode, at its frames");
        assert!(
            frames.windows(2).all(|w| w[0] < w[1]),
            "{tag}: the frames grow from episode to episode: {frames:?}"
        );
        for (i, (r, p)) in rows.iter().zip(points).enumerate() {
            assert_eq!(
                p.1 as f32,
                expected(tag, r, i),
                "{tag} at episode {}",
                r.episode
            );
            // Wall times keep the rows' training time apart.
            let (first_row, first_point) = (&rows[0], &points[0]);
            let apart = (p.2 - first_point.2) - (r.wall_clock_s - first_row.wall_clock_s);
            assert!(
                apart.abs() < 1e-3,
                "{tag} at episode {}: {apart}",
                r.episode
            );
        }
    }
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    let last = tags["episode/loss"].last().unwrap().2;
    assert!((now - last).abs() < 600.0, "wall time {last}, now {now}");
    rows
}

/// Each kind of evaluation has a win rate and a score point per row of `evaluations.csv`.
fn assert_evaluation_points(dir: &Path, tags: &BTreeMap<String, Vec<Point>>) {
    let rows: Vec<EvaluationRecord> = read_rows(&dir.join("evaluations.csv")).unwrap();
    for actions in ["sampled", "greedy"] {
        let rows: Vec<&EvaluationRecord> = rows.iter().filter(|r| r.actions == actions).collect();
        assert!(!rows.is_empty());
        for r in &rows {
            // The score logged is the row's: points for minus against, within its interval.
            let score = r.mean_points_for - r.mean_points_against;
            assert!((r.mean_score - score).abs() < 1e-9, "{r:?}");
            let (low, high) = (r.mean_score_low.unwrap(), r.mean_score_high.unwrap());
            assert!((low..=high).contains(&r.mean_score), "{r:?}");
        }
        for (what, value) in [
            (
                "win_rate",
                (|r: &EvaluationRecord| r.win_rate) as fn(&_) -> f64,
            ),
            ("score", |r| r.mean_score),
            ("episodes", |r| r.episode as f64),
        ] {
            let tag = format!("eval/{actions}/{what}");
            let points = tags.get(&tag).unwrap_or_else(|| panic!("no {tag}"));
            let expected: Vec<(u64, f32)> = rows
                .iter()
                .map(|r| (r.total_frames, value(r) as f32))
                .collect();
            let read: Vec<(u64, f32)> = points.iter().map(|p| (p.0, p.1 as f32)).collect();
            assert_eq!(read, expected, "{tag}");
        }
    }
}

fn tag_names(tags: &BTreeMap<String, Vec<Point>>) -> Vec<&str> {
    tags.keys().map(String::as_str).collect()
}

fn one_event_file(dir: &Path) -> String {
    let files = event_files(dir).unwrap();
    assert_eq!(files.len(), 1, "{files:?}");
    let name = files[0].file_name().unwrap().to_string_lossy().into_owned();
    let parts: Vec<&str> = name.split('.').collect();
    assert_eq!(parts[..3], ["events", "out", "tfevents"], "{name}");
    assert!(parts[3].parse::<u64>().is_ok(), "{name}");
    assert!(parts.len() > 5 && !parts[4].is_empty(), "{name}");
    assert_eq!(parts.last(), Some(&"pixel-perfect"), "{name}");
    name
}

fn each_episode_is_a_point_of_each_tag_equal_to_its_metrics_row() {
    for per_update in [1, 3] {
        let dir = tempfile::tempdir().unwrap();
        // 10 episodes of 3 per update: a last update of one.
        let config = TrainingConfig::new()
            .with_episodes(10)
            .with_hidden_size(8)
            .with_trajectories_per_update(per_update)
            .with_checkpoint_every(4);
        train_in(&config, &|| Ok(Lights::new()), dir.path(), StartMode::New).unwrap();
        one_event_file(dir.path());
        let tags = scalars(dir.path());
        assert_eq!(tag_names(&tags), EPISODE_TAGS);
        let ends = reinforce_ends(10, per_update);
        let rows = assert_episode_points(dir.path(), &tags, Some(&ends));
        assert_eq!(rows.len(), 10);
    }
}

fn evaluations_during_training_are_points_too() {
    let dir = tempfile::tempdir().unwrap();
    let config = TrainingConfig::new()
        .with_episodes(2)
        .with_max_steps(Some(50))
        .with_eval_every(Some(1))
        .with_eval_games(1)
        .with_seed(2);
    let pong = || Pong::new(config.pong());
    train_in(&config, &pong, dir.path(), StartMode::New).unwrap();
    let tags = scalars(dir.path());
    let mut expected: Vec<&str> = EPISODE_TAGS.to_vec();
    expected.extend([
        "eval/greedy/episodes",
        "eval/greedy/score",
        "eval/greedy/win_rate",
        "eval/sampled/episodes",
        "eval/sampled/score",
        "eval/sampled/win_rate",
    ]);
    expected.sort();
    assert_eq!(tag_names(&tags), expected);
    assert_episode_points(dir.path(), &tags, None);
    assert_evaluation_points(dir.path(), &tags);
    assert_eq!(tags["eval/sampled/win_rate"].len(), 2);
}

fn a_resumed_run_has_exactly_one_point_per_episode() {
    let config = TrainingConfig::new()
        .with_episodes(6)
        .with_max_steps(Some(50))
        .with_checkpoint_every(2)
        .with_eval_every(Some(2))
        .with_eval_games(1)
        .with_seed(4);
    let pong = || Pong::new(config.pong());
    let dir = tempfile::tempdir().unwrap();
    train_in(&config, &pong, dir.path(), StartMode::New).unwrap();
    let before = one_event_file(dir.path());
    assert_eq!(scalars(dir.path())["episode/loss"].len(), 6);

    // Lose the last checkpoint: the resumed run goes back to episode 4 and replays 5 and 6
    // (and their evaluation at 6) before it plays 7 and 8.
    std::fs::remove_dir_all(dir.path().join("checkpoints/episode-00000006")).unwrap();
    let rows_before = read_metrics(&dir.path().join("metrics.csv")).unwrap();
    // A second later, so that the new event file has a name of its own.
    std::thread::sleep(std::time::Duration::from_millis(1100));
    train_in(
        &config.clone().with_episodes(8),
        &pong,
        dir.path(),
        StartMode::Resume,
    )
    .unwrap();
    crate::common::assert_resumed_from(dir.path(), &rows_before, 4);
    let tags = scalars(dir.path());
    let rows = assert_episode_points(dir.path(), &tags, None);
    assert_eq!(rows.len(), 8);
    assert_evaluation_points(dir.path(), &tags);
    let episodes: Vec<f64> = tags["eval/greedy/episodes"].iter().map(|p| p.1).collect();
    assert_eq!(episodes, [2.0, 4.0, 6.0, 8.0]);
    let after = one_event_file(dir.path());
    assert_ne!(before, after, "the old event file is replaced");
}

fn a_run_started_over_keeps_no_point_of_the_old_one() {
    let dir = tempfile::tempdir().unwrap();
    let config = TrainingConfig::new().with_episodes(5).with_hidden_size(8);
    let lights = || Ok(Lights::new());
    train_in(&config, &lights, dir.path(), StartMode::New).unwrap();
    // A leftover of an interrupted rewrite is ignored and replaced.
    std::fs::write(dir.path().join(".tensorboard.partial"), b"torn").unwrap();
    let config = config.with_episodes(3).with_seed(9);
    train_in(&config, &lights, dir.path(), StartMode::Force).unwrap();
    one_event_file(dir.path());
    let tags = scalars(dir.path());
    assert_eq!(assert_episode_points(dir.path(), &tags, None).len(), 3);
    assert!(!dir.path().join(".tensorboard.partial").exists());
}

/// Every update tag has exactly one point per row of `updates.csv`, in order, of its value;
/// returns the number of rows.
fn assert_update_points(dir: &Path, tags: &BTreeMap<String, Vec<Point>>) -> usize {
    let rows: Vec<UpdateRecord> = read_rows(&dir.join("updates.csv")).unwrap();
    assert!(rows.len() >= 3, "{} updates", rows.len());
    type Field = (&'static str, fn(&UpdateRecord) -> f32);
    let fields: [Field; 10] = [
        ("update/policy_loss", |r| r.policy_loss),
        ("update/value_loss", |r| r.value_loss),
        ("update/entropy", |r| r.entropy),
        ("update/approx_kl", |r| r.approx_kl),
        ("update/clip_fraction", |r| r.clip_fraction),
        ("update/explained_variance", |r| r.explained_variance),
        ("update/learning_rate", |r| r.learning_rate as f32),
        ("update/grad_norm", |r| r.grad_norm as f32),
        ("update/updates", |r| r.update as f32),
        ("update/episodes", |r| r.episodes as f32),
    ];
    for (tag, value) in fields {
        let points = tags
            .get(tag)
            .unwrap_or_else(|| panic!("no {tag} points; tags: {:?}", tag_names(tags)));
        let read: Vec<(u64, f32)> = points.iter().map(|p| (p.0, p.1 as f32)).collect();
        let expected: Vec<(u64, f32)> = rows.iter().map(|r| (r.total_frames, value(r))).collect();
        assert_eq!(read, expected, "{tag}");
    }
    rows.len()
}

fn ppo_updates_are_points_too_once_each_after_a_resume() {
    // The lights on 4 emulators, 32 steps each per update: about 6 episodes an update.
    let config = TrainingConfig::new()
        .with_algorithm(Algorithm::Ppo)
        .with_episodes(60)
        .with_hidden_size(8)
        .with_num_envs(4)
        .with_rollout_steps(32)
        .with_checkpoint_every(20);
    let lights = || Ok(Lights::new());
    let dir = tempfile::tempdir().unwrap();
    train_in(&config, &lights, dir.path(), StartMode::New).unwrap();
    let tags = scalars(dir.path());
    let before = assert_update_points(dir.path(), &tags);
    // Live, each episode's frames/s is that of the episodes that ended in its update.
    let ends = update_ends(dir.path());
    assert_episode_points(dir.path(), &tags, Some(&ends));

    // Lose the last checkpoint: the resumed run replays the updates after the one before it.
    let newest = crate::common::checkpoint_names(dir.path()).pop().unwrap();
    std::fs::remove_dir_all(dir.path().join("checkpoints").join(newest)).unwrap();
    let rows_before = read_metrics(&dir.path().join("metrics.csv")).unwrap();
    let kept = crate::common::newest_checkpoint(dir.path());
    // A second later, so that the new event file has a name of its own.
    std::thread::sleep(std::time::Duration::from_millis(1100));
    let longer = config.with_episodes(90);
    train_in(&longer, &lights, dir.path(), StartMode::Resume).unwrap();
    crate::common::assert_resumed_from(dir.path(), &rows_before, kept);
    one_event_file(dir.path());
    let tags = scalars(dir.path());
    assert!(assert_update_points(dir.path(), &tags) > before);
    // Rebuilt from the rows kept, then live: one point per episode, each of the same value.
    let ends = update_ends(dir.path());
    assert_episode_points(dir.path(), &tags, Some(&ends));
}

/// `kill -9` twice, while points are being appended (the file open, a buffer perhaps half
/// written), then a resume to the end: one event file, one point per episode, each its row.
fn a_run_killed_while_its_event_file_is_open_resumes_to_one_point_per_episode() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let train = |resume: bool| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_pixel-perfect"));
        c.args([
            "train",
            "--episodes",
            "120",
            "--max-steps",
            "100",
            "--hidden-size",
            "8",
        ])
        .args(["--checkpoint-every", "7", "--seed", "3", "--out"])
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
        if resume {
            c.arg("--resume");
        }
        c
    };
    for (round, at) in [(0, 15), (1, 45)] {
        let mut child = train(round > 0).spawn().unwrap();
        let start = std::time::Instant::now();
        while crate::common::episodes_done(&out) < at {
            assert!(
                start.elapsed().as_secs() < 120,
                "no progress to episode {at}"
            );
            assert!(child.try_wait().unwrap().is_none(), "the run ended early");
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        child.kill().unwrap();
        child.wait().unwrap();
        // A second later, so that the resumed run's event file has a name of its own.
        std::thread::sleep(std::time::Duration::from_millis(1100));
    }
    let done = train(true).output().unwrap();
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    one_event_file(&out);
    let rows = assert_episode_points(&out, &scalars(&out), None);
    assert_eq!(rows.len(), 120);
}
