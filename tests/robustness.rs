//! Runs that survive crashes: kill -9 at random moments, damaged checkpoints, two processes on
//! one run, NaN, a full disk.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use burn::backend::NdArray;
use common::{train_in, without_wall_clock, Lights};
use pixel_perfect::config::TrainingConfig;
use pixel_perfect::metrics::read_metrics;
use pixel_perfect::run_dir::StartMode;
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

fn newest_checkpoint(run: &Path) -> u64 {
    std::fs::read_dir(run.join("checkpoints"))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            e.file_name()
                .into_string()
                .ok()?
                .strip_prefix("episode-")?
                .parse()
                .ok()
        })
        .max()
        .unwrap_or(0)
}

#[test]
fn kill_9_at_random_moments_then_resume_gives_the_uninterrupted_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    let out = finish(train_command(&whole, &[]).spawn().unwrap());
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
    loop {
        let extra: &[&str] = if first { &[] } else { &["--resume"] };
        first = false;
        let mut child = train_command(&run, extra).spawn().unwrap();
        let deadline = Instant::now() + Duration::from_millis(rng.random_range(150..900));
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
            }
        }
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
            newest_checkpoint(&run) + 4 >= complete as u64,
            "{} vs {complete}",
            newest_checkpoint(&run)
        );
        assert!(kills < 60, "the run never finished");
    }
    assert!(
        kills >= 3,
        "only {kills} kills: the test did not interrupt enough"
    );
    let resumed = without_wall_clock(read_metrics(&run.join("metrics.csv")).unwrap());
    assert_eq!(resumed, expected);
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
    assert!(policy.snapshot().is_finite());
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

/// A disk that fills up: a 2 MB tmpfs, too small for the first checkpoint (the policy alone is
/// 5 MB). Needs root to mount; CI runs as root.
#[test]
fn a_full_disk_is_a_clear_error_and_leaves_nothing_that_looks_complete() {
    let dir = tempfile::tempdir().unwrap();
    let mount: PathBuf = dir.path().join("small");
    std::fs::create_dir(&mount).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
        .arg(&mount)
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !mounted {
        assert!(!is_root(), "root could not mount a tmpfs");
        eprintln!("skipped: mounting a small filesystem needs root");
        return;
    }
    let run = mount.join("run");
    let out = finish(train_command(&run, &["--episodes", "4"]).spawn().unwrap());
    let stderr = String::from_utf8_lossy(&out.stderr);
    let listing: Vec<String> = walk(&run);
    Command::new("umount").arg(&mount).status().unwrap();
    assert!(!out.status.success());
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

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| o.stdout.starts_with(b"0"))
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
