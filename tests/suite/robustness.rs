//! Runs that survive crashes: kill -9 at random moments, a stop at any moment, damaged
//! checkpoints, two processes on one run, NaN, a full disk.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use crate::common::{
    checkpoint_names, checkpoints_of, newest_checkpoint, train_in, train_until, without_wall_clock,
    Lights, B,
};
use burn::backend::NdArray;
use pixel_perfect::agent::PolicyAgent;
use pixel_perfect::checkpoint;
use pixel_perfect::config::TrainingConfig;
use pixel_perfect::metrics::{read_metrics, EpisodeRecord};
use pixel_perfect::run_dir::StartMode;
use pixel_perfect::train::StopRequest;
use pong_env::{Environment, Pong, PongConfig};
use rand::{Rng, SeedableRng};

const BIN: &str = env!("CARGO_BIN_EXE_pixel-perfect");
const TRAIN: [&str; 7] = [
    "train",
    "--max-steps",
    "60",
    "--checkpoint-every",
    "4",
    "--seed",
    "9",
];

/// `train` of a small agent into `out`; `extra` may set `--episodes` (40 otherwise).
fn train_command(out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(BIN);
    c.args(TRAIN)
        .arg("--out")
        .arg(out)
        .args(extra)
        .env_remove("RUST_BACKTRACE");
    if !extra.contains(&"--episodes") {
        c.args(["--episodes", "40"]);
    }
    c.stdout(Stdio::null()).stderr(Stdio::piped());
    c
}

fn finish(child: Child) -> Output {
    child.wait_with_output().unwrap()
}

#[test]
#[ignore = "long: a many-kill resume loop, about 35 s"]
fn kill_9_at_random_moments_then_resume_gives_the_uninterrupted_metrics() {
    kill_9_then_resume(&[], 4);
}

/// PPO's checkpoints also hold the value head, the in-place optimizer's moments and each
/// emulator's episode in progress: `updates.csv` must come out as uninterrupted too.
#[test]
#[ignore = "long: a many-kill resume loop, about 40 s"]
fn kill_9_at_random_moments_then_resume_gives_the_uninterrupted_ppo_run() {
    let ppo = [
        "--algorithm",
        "ppo",
        "--num-envs",
        "2",
        "--rollout-steps",
        "32",
    ];
    // A checkpoint follows the update in which the interval's episodes end, and an update may
    // end one episode per emulator.
    kill_9_then_resume(&ppo, 4 + 2);
}

/// Kills `train ... extra` at random moments and resumes it until it finishes; each
/// interruption may lose at most `lost_at_most` episodes, and the end must be the
/// uninterrupted run's.
fn kill_9_then_resume(extra: &[&str], lost_at_most: u64) {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    let out = finish(train_command(&whole, extra).spawn().unwrap());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let expected = without_wall_clock(read_metrics(&whole.join("metrics.csv")).unwrap());
    assert_eq!(expected.len(), 40);

    let run = dir.path().join("killed");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let mut kills = 0;
    let mut first = true;
    // A kill before the process writes its first new checkpoint loses everything it did, and
    // on a slow machine start-up alone can outlast the window: widen it after each such kill,
    // so the run always moves on while the moments stay random (up to a limit: a run that
    // cannot move on in 20 s a try, or finish in 5 minutes, fails the test).
    let mut latest_kill_ms = 900.0_f64;
    let started = Instant::now();
    loop {
        let checkpoint_before = newest_checkpoint(&run);
        // The rows up to that checkpoint, wall clock and all: a resume must keep them as they
        // are (a run started over would write them again, at times of its own).
        let kept = |rows: Vec<EpisodeRecord>| -> Vec<EpisodeRecord> {
            rows.into_iter().take(checkpoint_before as usize).collect()
        };
        let rows_before = kept(read_metrics(&run.join("metrics.csv")).unwrap_or_default());
        let mut args = extra.to_vec();
        if !first {
            args.push("--resume");
        }
        first = false;
        let mut child = train_command(&run, &args).spawn().unwrap();
        let deadline =
            Instant::now() + Duration::from_millis(rng.random_range(150..latest_kill_ms as u64));
        let mut done = None;
        while Instant::now() < deadline {
            if let Some(status) = child.try_wait().unwrap() {
                done = Some(status);
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        match done {
            Some(status) => {
                let output = finish(child);
                assert!(
                    status.success(),
                    "{}",
                    String::from_utf8_lossy(&output.stderr)
                );
                break;
            }
            None => {
                child.kill().unwrap(); // SIGKILL
                child.wait().unwrap();
                kills += 1;
                if newest_checkpoint(&run) == checkpoint_before {
                    latest_kill_ms = (latest_kill_ms * 1.5).min(20_000.0);
                }
            }
        }
        let rows_after = kept(read_metrics(&run.join("metrics.csv")).unwrap_or_default());
        assert_eq!(
            rows_after, rows_before,
            "the process resumed from episode {checkpoint_before} played them again"
        );
        // Every complete row is valid; at most one torn row at the end.
        let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap_or_default();
        let complete = text.matches('\n').count().saturating_sub(1);
        let rows = read_metrics(&run.join("metrics.csv"))
            .map(|r| r.len())
            .unwrap_or(0);
        assert!(
            rows == complete || rows == complete + 1,
            "{rows} rows of {complete} lines"
        );
        // At most the checkpoint interval is lost.
        assert!(
            newest_checkpoint(&run) + lost_at_most >= complete as u64,
            "{} vs {complete}",
            newest_checkpoint(&run)
        );
        assert!(
            kills < 60 && started.elapsed() < Duration::from_secs(300),
            "the run never finished: {kills} kills in {:.0?}, the last window {latest_kill_ms:.0} ms",
            started.elapsed()
        );
    }
    assert!(
        kills >= 3,
        "only {kills} kills: the test did not interrupt enough"
    );
    let resumed = without_wall_clock(read_metrics(&run.join("metrics.csv")).unwrap());
    assert_eq!(resumed, expected);
    // A2C and PPO log their updates: those must come out as uninterrupted too.
    let logs_updates = extra.contains(&"--algorithm");
    assert_eq!(whole.join("updates.csv").exists(), logs_updates);
    if logs_updates {
        assert_eq!(updates(&run), updates(&whole));
    }
}

/// `updates.csv` without its wall-clock column.
fn updates(run: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(run.join("updates.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let clock = header.iter().position(|c| *c == "wall_clock_s").unwrap();
    text.lines()
        .map(|line| {
            let mut cells: Vec<&str> = line.split(',').collect();
            cells.remove(clock);
            cells.join(",")
        })
        .collect()
}

/// A stop request that arrives the `n`-th time training asks whether to stop, and stays.
struct StopOnAsking {
    n: usize,
    asked: AtomicUsize,
}

impl StopOnAsking {
    fn new(n: usize) -> Self {
        Self {
            n,
            asked: AtomicUsize::new(0),
        }
    }
}

impl StopRequest for StopOnAsking {
    fn requested(&self, _trained_s: f64) -> bool {
        self.asked.fetch_add(1, Ordering::SeqCst) + 1 >= self.n
    }
}

#[test]
fn a_stop_at_any_moment_leaves_a_checkpoint_of_the_last_episode_played() {
    // Whichever time training asks, a stop then must end with a checkpoint (and model.mpk) of
    // the last episode played, from which a resumed run plays what an uninterrupted one would.
    // Checkpoints are far apart here: only the one written at the stop can hold that episode.
    let config = TrainingConfig::new()
        .with_episodes(5)
        .with_checkpoint_every(100)
        .with_hidden_size(4);
    let make_env = || Ok(Lights::new());
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    train_in(&config, &make_env, &whole, StartMode::New).unwrap();
    let expected = without_wall_clock(read_metrics(&whole.join("metrics.csv")).unwrap());
    let mut stopped_midway = 0;
    for n in 1..=12 {
        let run = dir.path().join(format!("stop-{n}"));
        let summary = train_until(
            &config,
            &make_env,
            &run,
            StartMode::New,
            &StopOnAsking::new(n),
        )
        .unwrap();
        let played = summary.counters.episodes;
        let rows = read_metrics(&run.join("metrics.csv")).unwrap();
        assert_eq!(rows.len() as u64, played, "stop on asking {n}");
        if played == 0 {
            assert!(checkpoint_names(&run).is_empty(), "stop on asking {n}");
            continue;
        }
        assert_eq!(
            newest_checkpoint(&run),
            played,
            "stop on asking {n}: {played} episodes played, checkpoints {:?}",
            checkpoint_names(&run)
        );
        let checkpointed = run.join(format!("checkpoints/episode-{played:08}/model.mpk"));
        let read = |path: &Path| {
            std::fs::read(path).unwrap_or_else(|e| panic!("stop on asking {n}: {path:?}: {e}"))
        };
        assert!(
            read(&run.join("model.mpk")) == read(&checkpointed),
            "stop on asking {n}: model.mpk is not the last episode's policy"
        );
        if summary.stopped {
            stopped_midway += 1;
            train_in(&config, &make_env, &run, StartMode::Resume).unwrap();
            let resumed = without_wall_clock(read_metrics(&run.join("metrics.csv")).unwrap());
            assert_eq!(resumed, expected, "stop on asking {n}, then resumed");
        }
    }
    assert!(
        stopped_midway >= 4,
        "only {stopped_midway} stops between the first episode and the last"
    );
}

#[test]
fn a_damaged_newest_checkpoint_falls_back_to_the_one_before() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let out = finish(train_command(&run, &["--episodes", "12"]).spawn().unwrap());
    assert!(out.status.success());
    let newest = run.join("checkpoints/episode-00000012/model.mpk");
    let mut bytes = std::fs::read(&newest).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x55; // a flipped byte inside the weights still parses: the checksum tells
    std::fs::write(&newest, bytes).unwrap();
    let out = finish(
        train_command(&run, &["--episodes", "16", "--resume"])
            .spawn()
            .unwrap(),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("episode-00000012/model.mpk is damaged"),
        "{stderr}"
    );
    assert!(stderr.contains("resuming from"), "{stderr}");
    assert_eq!(read_metrics(&run.join("metrics.csv")).unwrap().len(), 16);

    // With every checkpoint damaged, resume refuses and names them.
    for entry in std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .flatten()
    {
        std::fs::write(entry.path().join("optimizer.mpk"), b"truncated").unwrap();
    }
    let out = finish(
        train_command(&run, &["--episodes", "20", "--resume"])
            .spawn()
            .unwrap(),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("no checkpoint")
            && stderr.contains("optimizer.mpk")
            && stderr.contains("--force"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"));

    // A truncated model file: eval names it.
    let model = run.join("model.mpk");
    let bytes = std::fs::read(&model).unwrap();
    std::fs::write(&model, &bytes[..bytes.len() / 3]).unwrap();
    let out = Command::new(BIN)
        .args(["eval", "--model"])
        .arg(&run)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("model.mpk") && !stderr.contains("panicked"),
        "{stderr}"
    );
}

/// Flips a byte in the middle of `file`: it still parses, its checksum tells.
fn damage(file: &Path) {
    let mut bytes = std::fs::read(file).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x55;
    std::fs::write(file, bytes).unwrap();
}

/// Loads the checkpoint folder `checkpoint` (of a Pong agent of the default sizes, maybe set
/// aside) on its own; returns its episodes.
fn load_checkpoint(checkpoint: &Path) -> anyhow::Result<u64> {
    let root = tempfile::tempdir()?;
    // Under a checkpoint's name whatever its own: the episodes come from its counters.
    let copy = root.path().join("episode-00000000");
    std::fs::create_dir(&copy)?;
    for entry in std::fs::read_dir(checkpoint)? {
        let entry = entry?;
        std::fs::copy(entry.path(), copy.join(entry.file_name()))?;
    }
    let device = Default::default();
    let mut agent = PolicyAgent::<B>::new(model::PolicyConfig::new().init(0, &device), 1e-4);
    let counters = checkpoint::load_latest(root.path(), &mut agent, &device)?;
    Ok(counters.expect("one checkpoint").episodes)
}

#[test]
fn a_damaged_checkpoint_is_set_aside_and_never_kept_in_place_of_a_good_one() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    // A checkpoint every 4 episodes and one at the end: 8 and 10.
    let out = finish(train_command(&run, &["--episodes", "10"]).spawn().unwrap());
    assert!(out.status.success());
    assert_eq!(checkpoint_names(&run), checkpoints_of(&[8, 10]));
    damage(&run.join("checkpoints/episode-00000010/model.mpk"));

    // Resumed from 8, the run writes 12: of 8, 10 and 12 the last two are the damaged 10 and
    // 12, unless 10 was set aside.
    let out = finish(
        train_command(&run, &["--episodes", "12", "--resume"])
            .spawn()
            .unwrap(),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let aside = run.join("checkpoints/damaged-episode-00000010");
    assert!(
        stderr.contains("episode-00000010/model.mpk is damaged")
            && stderr.contains(&format!("set aside as {}", aside.display()))
            && stderr.contains("resuming from"),
        "{stderr}"
    );
    let mut expected = vec!["damaged-episode-00000010".to_string()];
    expected.extend(checkpoints_of(&[8, 12]));
    assert_eq!(checkpoint_names(&run), expected);
    for episodes in [8, 12] {
        let kept = run.join(format!("checkpoints/episode-{episodes:08}"));
        assert_eq!(load_checkpoint(&kept).unwrap(), episodes);
    }
    // What was damaged is kept for a look, still damaged.
    let err = load_checkpoint(&aside).unwrap_err();
    assert!(format!("{err:#}").contains("is damaged"), "{err:#}");

    // Training on: the last two good ones are kept, the damaged one stays aside.
    let out = finish(
        train_command(&run, &["--episodes", "16", "--resume"])
            .spawn()
            .unwrap(),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("damaged"), "{stderr}");
    let mut expected = vec!["damaged-episode-00000010".to_string()];
    expected.extend(checkpoints_of(&[12, 16]));
    assert_eq!(checkpoint_names(&run), expected);
    for episodes in [12, 16] {
        let kept = run.join(format!("checkpoints/episode-{episodes:08}"));
        assert_eq!(load_checkpoint(&kept).unwrap(), episodes);
    }
    assert_eq!(read_metrics(&run.join("metrics.csv")).unwrap().len(), 16);
}

#[test]
fn a_second_process_on_a_run_is_refused_and_a_crashed_ones_lock_does_not_block() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut first = train_command(&run, &["--episodes", "100000"])
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !run.join("metrics.csv").exists() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the first run did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = finish(
        train_command(&run, &["--episodes", "100000", "--resume"])
            .spawn()
            .unwrap(),
    );
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success());
    assert!(
        stderr.contains("in use by another training process")
            && stderr.contains(&first.id().to_string()),
        "{stderr}"
    );

    first.kill().unwrap();
    first.wait().unwrap();
    let third = finish(
        train_command(&run, &["--episodes", "8", "--resume"])
            .spawn()
            .unwrap(),
    );
    assert!(
        third.status.success(),
        "{}",
        String::from_utf8_lossy(&third.stderr)
    );
}

#[test]
fn a_nan_stops_training_and_keeps_the_last_good_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let config = TrainingConfig::new()
        .with_episodes(10)
        .with_checkpoint_every(1)
        .with_hidden_size(4);
    let make_env = || Ok(Lights::poisoned_after(3));
    let err = train_in(&config, &make_env, dir.path(), StartMode::New).unwrap_err();
    let message = format!("{err:#}");
    assert!(
        message.contains("episode 4") && message.contains("not a finite number"),
        "{message}"
    );
    assert_eq!(
        read_metrics(&dir.path().join("metrics.csv")).unwrap().len(),
        3
    );
    assert_eq!(newest_checkpoint(dir.path()), 3);
    let policy = model::Policy::<NdArray>::load(dir.path(), &Default::default()).unwrap();
    assert!(policy.weights().is_finite());
}

#[test]
fn parameters_that_become_infinite_stop_training_and_keep_the_last_good_checkpoint() {
    // Three good episodes, then the same run under a learning rate so large (1e39 is beyond
    // f32) that the optimizer's step makes the parameters infinite or NaN: the check after the
    // step must stop training there, before anything of that step is written.
    let dir = tempfile::tempdir().unwrap();
    let config = TrainingConfig::new()
        .with_episodes(3)
        .with_checkpoint_every(1)
        .with_hidden_size(4);
    let make_env = || Ok(Lights::new());
    train_in(&config, &make_env, dir.path(), StartMode::New).unwrap();
    let good_model = std::fs::read(dir.path().join("model.mpk")).unwrap();
    let blowing_up = config.clone().with_episodes(10).with_learning_rate(1e39);
    // The run's config as if it had been started so (resume refuses other hyperparameters).
    std::fs::write(dir.path().join("config.json"), blowing_up.to_string()).unwrap();
    let err = train_in(&blowing_up, &make_env, dir.path(), StartMode::Resume).unwrap_err();
    let message = format!("{err:#}");
    assert!(
        message.contains("episode 4: a parameter of the policy became infinite or NaN")
            && message.contains("the last good checkpoint, of episode 3, is kept in")
            && message.contains("smaller learning rate"),
        "{message}"
    );
    assert_eq!(
        read_metrics(&dir.path().join("metrics.csv")).unwrap().len(),
        3
    );
    assert_eq!(checkpoint_names(dir.path()), checkpoints_of(&[2, 3]));
    assert!(
        std::fs::read(dir.path().join("model.mpk")).unwrap() == good_model,
        "model.mpk is no longer the policy of episode 3"
    );
    let policy = model::Policy::<NdArray>::load(dir.path(), &Default::default()).unwrap();
    assert!(policy.weights().is_finite());

    // The checkpoint kept carries on under a sane learning rate.
    let sane = config.clone().with_episodes(5);
    std::fs::write(dir.path().join("config.json"), sane.to_string()).unwrap();
    train_in(&sane, &make_env, dir.path(), StartMode::Resume).unwrap();
    assert_eq!(
        read_metrics(&dir.path().join("metrics.csv")).unwrap().len(),
        5
    );
}

#[test]
fn an_unwritable_output_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a-file"), b"").unwrap();
    let out = finish(
        train_command(&dir.path().join("a-file/run"), &[])
            .spawn()
            .unwrap(),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("a-file/run") && !stderr.contains("panicked"),
        "{stderr}"
    );
}

/// Set to 1, lets [`a_full_disk_is_a_clear_error_and_leaves_nothing_that_looks_complete`]
/// pass without running where it cannot mount its filesystem.
const SKIP_MOUNT: &str = "PIXEL_PERFECT_SKIP_MOUNT_TESTS";

/// A disk that fills up: a 2 MB tmpfs, too small for the first checkpoint (the policy alone is
/// 5 MB). Mounting needs root; CI runs as root. Where it cannot mount, the test fails rather
/// than passing without having run, unless `PIXEL_PERFECT_SKIP_MOUNT_TESTS=1` says to skip it;
/// [`a_file_that_cannot_grow_is_a_clear_error_and_leaves_nothing_that_looks_complete`] checks
/// the same without a mount.
#[test]
fn a_full_disk_is_a_clear_error_and_leaves_nothing_that_looks_complete() {
    let dir = tempfile::tempdir().unwrap();
    let mount: PathBuf = dir.path().join("small");
    std::fs::create_dir(&mount).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
        .arg(&mount)
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !mounted {
        if std::env::var(SKIP_MOUNT).is_ok_and(|v| v == "1") {
            eprintln!("skipped, as {SKIP_MOUNT}=1 asks: could not mount a small filesystem");
            return;
        }
        panic!(
            "this test mounts a 2 MB tmpfs, and {}: run it as root (CI does), or set \
             {SKIP_MOUNT}=1 to skip it knowingly",
            if is_root() {
                "root could not mount one here"
            } else {
                "that needs root"
            }
        );
    }
    let unmount = Unmount(mount.clone());
    let run = mount.join("run");
    let out = finish(train_command(&run, &["--episodes", "4"]).spawn().unwrap());
    let listing: Vec<String> = walk(&run);
    drop(unmount);
    assert_failed_writing_the_first_checkpoint(&out, &listing);
}

/// The full disk as a limit on the size of a file, below the policy's 5 MB (`ulimit -f 4096`:
/// 2 MB in dash's 512-byte blocks, 4 MB in bash's), with SIGXFSZ ignored so that a write past
/// it fails rather than killing the process. Needs no root.
#[test]
fn a_file_that_cannot_grow_is_a_clear_error_and_leaves_nothing_that_looks_complete() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let train = train_command(&run, &["--episodes", "4"]);
    let out = Command::new("sh")
        .arg("-c")
        .arg("trap '' XFSZ && ulimit -f 4096 && exec \"$0\" \"$@\"")
        .arg(train.get_program())
        .args(train.get_args())
        .env_remove("RUST_BACKTRACE")
        .stdout(Stdio::null())
        .output()
        .unwrap();
    assert_failed_writing_the_first_checkpoint(&out, &walk(&run));
}

/// A run of 4 episodes that could not write its checkpoint: a clear error, and nothing in the
/// run directory (`listing`) that looks complete.
fn assert_failed_writing_the_first_checkpoint(out: &Output, listing: &[String]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("could not write") && !stderr.contains("panicked"),
        "{stderr}"
    );
    assert!(
        !listing
            .iter()
            .any(|p| p.ends_with("checkpoints/episode-00000004")),
        "{listing:?}"
    );
    assert!(
        !listing
            .iter()
            .any(|p| p.ends_with("/model.mpk") && !p.contains(".partial")),
        "{listing:?}"
    );
}

/// Unmounts its path when dropped, however the test ends.
struct Unmount(PathBuf);

impl Drop for Unmount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| o.stdout.starts_with(b"0\n"))
        .unwrap_or(false)
}

fn walk(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        out.push(entry.path().display().to_string());
        if entry.path().is_dir() {
            out.extend(walk(&entry.path()));
        }
    }
    out
}

#[test]
fn eval_of_a_model_whose_sizes_do_not_match_its_config_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let policy = model::PolicyConfig::new()
        .with_hidden_size(8)
        .init::<NdArray>(0, &Default::default());
    policy.save(&dir.path().join("model")).unwrap();
    std::fs::write(
        dir.path().join("model.json"),
        r#"{"input_size":6400,"hidden_size":200,"num_actions":2}"#,
    )
    .unwrap();
    let out = Command::new(BIN)
        .args(["eval", "--model"])
        .arg(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("200 hidden")
            && stderr.contains("8 hidden")
            && !stderr.contains("panicked"),
        "{stderr}"
    );
}

#[test]
fn pong_runs_in_the_crash_test_are_deterministic() {
    // The kill test compares against an uninterrupted run; that needs two runs of the same
    // seed to agree in the first place.
    let config = PongConfig {
        max_steps: Some(60),
        seed: 9,
        ..PongConfig::default()
    };
    let mut a = Pong::new(config.clone()).unwrap();
    let mut b = Pong::new(config).unwrap();
    for env in [&mut a, &mut b] {
        env.reset(Some(1)).unwrap();
    }
    for t in 0..60 {
        assert_eq!(
            a.step(t % 2).unwrap().observation,
            b.step(t % 2).unwrap().observation
        );
    }
}
