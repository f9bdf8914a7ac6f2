//! Sweeps run here: agents x seeds as ordinary `train` runs, Ctrl-C and SIGTERM passed on to
//! them, resuming only what is unfinished, a failing run among working ones, the Slurm script
//! run by hand, bad flags; and SIGTERM to a `train` process, which must stop it with its
//! checkpoint written as Ctrl-C does.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::common::{
    assert_ok, assert_resumed_from, assert_user_error, episodes_done, metrics, newest_checkpoint,
};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use pixel_perfect::files::RunLock;
use pixel_perfect::metrics::{read_metrics, EpisodeRecord};

const BIN: &str = env!("CARGO_BIN_EXE_pixel-perfect");

/// Two tiny agents; `EPISODES` is replaced. 120 steps: each episode loses points, so that
/// the losses differ from seed to seed.
const EXPERIMENT: &str = r#"
description = "two tiny agents for sweep tests"
[[agents]]
name = "a"
max_steps = 120
hidden_size = 8
episodes = EPISODES
checkpoint_every = 2

[[agents]]
name = "b"
max_steps = 120
hidden_size = 8
episodes = EPISODES
checkpoint_every = 2
baseline = "mean"
"#;

/// A temporary folder with `tiny.toml`, its agents trained for `episodes`.
fn setup(episodes: u64) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("tiny.toml");
    std::fs::write(&file, EXPERIMENT.replace("EPISODES", &episodes.to_string())).unwrap();
    (dir, file)
}

fn command(dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(BIN);
    c.args(args)
        .current_dir(dir)
        .env_remove("RUST_BACKTRACE")
        .stdin(Stdio::null());
    c
}

fn run(dir: &Path, args: &[&str]) -> Output {
    command(dir, args).output().expect("the binary runs")
}

fn spawn(dir: &Path, args: &[&str]) -> Child {
    command(dir, args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// Waits until `ready` holds, failing after 60 s.
fn wait_for(what: &str, mut ready: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ready() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "{what}: timed out"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn signal(child: &Child, signal: Signal) {
    kill(Pid::from_raw(child.id() as i32), signal).unwrap();
}

/// `train --from tiny.toml --agent A --seed S` into `out`: what a sweep's run must equal.
fn reference(dir: &Path, file: &Path, agent: &str, seed: u64, out: &Path) -> Vec<EpisodeRecord> {
    let file = file.to_str().unwrap();
    let seed = seed.to_string();
    let output = run(
        dir,
        &[
            "train",
            "--from",
            file,
            "--agent",
            agent,
            "--seed",
            &seed,
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_ok(&output);
    metrics(out)
}

fn attempts(run: &Path) -> usize {
    std::fs::read_to_string(run.join("train.log"))
        .unwrap_or_default()
        .lines()
        .filter(|l| l.starts_with("== "))
        .count()
}

#[test]
fn sigterm_stops_a_train_run_with_its_checkpoint_and_it_resumes_to_the_uninterrupted_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let train = |out: &Path, extra: &[&str]| -> Vec<String> {
        let mut args: Vec<String> = [
            "train",
            "--max-steps",
            "120",
            "--hidden-size",
            "8",
            "--checkpoint-every",
            "5",
            "--seed",
            "9",
            "--episodes",
            "60",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        args.push(out.display().to_string());
        args.extend(extra.iter().map(|s| s.to_string()));
        args
    };
    let whole = dir.path().join("whole");
    let args = train(&whole, &[]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    assert_ok(&run(dir.path(), &refs));
    let expected = metrics(&whole);
    assert_eq!(expected.len(), 60);

    let stopped = dir.path().join("stopped");
    let args = train(&stopped, &[]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let child = spawn(dir.path(), &refs);
    wait_for("six episodes", || episodes_done(&stopped) >= 6);
    // Twice, as a preempting scheduler may: the second must not cut the checkpoint short.
    signal(&child, Signal::SIGTERM);
    signal(&child, Signal::SIGTERM);
    let output = child.wait_with_output().unwrap();
    let stderr = text(&output.stderr);
    assert!(
        output.status.success(),
        "SIGTERM must stop training cleanly: {:?}\n{stderr}",
        output.status
    );
    assert!(stderr.contains("SIGTERM: stopping"), "{stderr}");
    assert!(stderr.contains("checkpoint written"), "{stderr}");
    let done = episodes_done(&stopped);
    assert!(done < 60, "it did not stop: {done} episodes");
    assert_eq!(
        newest_checkpoint(&stopped),
        done as u64,
        "the checkpoint is of the episode it stopped at"
    );

    let before = read_metrics(&stopped.join("metrics.csv")).unwrap();
    let args = train(&stopped, &["--resume"]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    assert_ok(&run(dir.path(), &refs));
    assert_eq!(metrics(&stopped), expected);
    assert_resumed_from(&stopped, &before, done as u64);
}

#[test]
fn a_sweep_is_one_train_run_per_agent_and_seed_and_status_shows_them() {
    let (tmp, file) = setup(6);
    let dir = tmp.path();
    let out = dir.join("sweep");
    let output = run(
        dir,
        &[
            "sweep",
            "tiny.toml",
            "--seeds",
            "0,3",
            "--jobs",
            "2",
            "--out",
            "sweep",
        ],
    );
    assert_ok(&output);
    let stderr = text(&output.stderr);
    assert!(stderr.contains("4 done"), "{stderr}");

    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(manifest["experiment"], "tiny");
    assert_eq!(manifest["agents"], serde_json::json!(["a", "b"]));
    assert_eq!(manifest["seeds"], serde_json::json!([0, 3]));
    assert_eq!(manifest["runs"].as_array().unwrap().len(), 4);
    let command: Vec<String> =
        serde_json::from_value(manifest["runs"][1]["command"].clone()).unwrap();
    assert_eq!(
        command[0],
        std::fs::canonicalize(BIN).unwrap().display().to_string()
    );
    assert_eq!(
        command[1..],
        [
            "train",
            "--from",
            &std::fs::canonicalize(&file).unwrap().display().to_string(),
            "--agent",
            "a",
            "--seed",
            "3",
            "--out",
            &out.join("a/seed-3").display().to_string(),
            "--resume"
        ]
    );

    for agent in ["a", "b"] {
        for seed in [0, 3] {
            let run_dir = out.join(agent).join(format!("seed-{seed}"));
            for f in ["config.json", "metrics.csv", "model.mpk", "train.log"] {
                assert!(run_dir.join(f).is_file(), "{agent} seed {seed}: no {f}");
            }
            let alone = dir.join("alone").join(agent).join(seed.to_string());
            let expected = reference(dir, &file, agent, seed, &alone);
            assert_eq!(expected.len(), 6);
            assert_eq!(metrics(&run_dir), expected, "{agent} seed {seed}");
            assert_eq!(
                std::fs::read_to_string(run_dir.join("config.json")).unwrap(),
                std::fs::read_to_string(alone.join("config.json")).unwrap()
            );
        }
    }
    // The seeds differ: the runs are not one run copied.
    assert_ne!(
        metrics(&out.join("a/seed-0")),
        metrics(&out.join("a/seed-3"))
    );

    let status = run(dir, &["status", "sweep"]);
    assert_ok(&status);
    let table = text(&status.stdout);
    assert!(table.contains("sweep tiny"), "{table}");
    let done: Vec<&str> = table
        .lines()
        .filter(|l| l.contains("6/6") && l.ends_with("done"))
        .collect();
    assert_eq!(done.len(), 4, "{table}");

    // The directory holds a sweep: a new one is refused, --resume has nothing to do.
    let again = run(
        dir,
        &["sweep", "tiny.toml", "--seeds", "0,3", "--out", "sweep"],
    );
    assert_user_error(&again, &["already holds", "--resume", "--force"]);
    let resumed = run(
        dir,
        &[
            "sweep",
            "tiny.toml",
            "--seeds",
            "0,3",
            "--out",
            "sweep",
            "--resume",
        ],
    );
    assert_ok(&resumed);
    assert!(text(&resumed.stderr).contains("all 4 runs are done"));
    assert_eq!(attempts(&out.join("b/seed-3")), 1);
}

/// Two tiny agents whose runs end at 1,500 emulator frames (about four 120-step episodes),
/// their `episodes` far beyond, as the PPO experiments set them.
const BY_FRAMES: &str = r#"
description = "runs ended by their frames"
[[agents]]
name = "a"
max_steps = 120
hidden_size = 8
episodes = 1000000
max_frames = 1500
checkpoint_every = 2

[[agents]]
name = "b"
max_steps = 120
hidden_size = 8
episodes = 1000000
max_frames = 1500
checkpoint_every = 2
"#;

#[test]
fn a_run_is_done_when_it_says_it_finished_whatever_ended_it() {
    let dir = tempfile::tempdir().unwrap();
    let dir = dir.path();
    std::fs::write(dir.join("frames.toml"), BY_FRAMES).unwrap();
    let sweep = |extra: &[&str]| {
        let mut args = vec!["sweep", "frames.toml", "--seeds", "0", "--out", "sweep"];
        args.extend(extra);
        run(dir, &args)
    };
    let output = sweep(&[]);
    assert_ok(&output);
    assert!(
        text(&output.stderr).contains("2 done"),
        "{}",
        text(&output.stderr)
    );
    let run_a = dir.join("sweep/a/seed-0");
    let episodes = metrics(&run_a).len();
    assert!(episodes < 10, "{episodes} episodes");
    let finished: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_a.join("finished.json")).unwrap())
            .unwrap();
    assert_eq!(finished["episodes"], episodes as u64);
    assert!(finished["total_frames"].as_u64().unwrap() >= 1500);

    // Ended by their frames, both runs are done: status says so, with their frame limit,
    // and nothing is left to resume or to submit.
    let table = text(&run(dir, &["status", "sweep"]).stdout);
    let done: Vec<&str> = table
        .lines()
        .filter(|l| l.contains("/1,500") && l.ends_with("done"))
        .collect();
    assert_eq!(done.len(), 2, "{table}");
    let resumed = sweep(&["--resume"]);
    assert_ok(&resumed);
    assert!(
        text(&resumed.stderr).contains("all 2 runs are done"),
        "{}",
        text(&resumed.stderr)
    );
    let submit = sweep(&["--resume", "--slurm", "--dry-run"]);
    assert_ok(&submit);
    assert!(
        text(&submit.stderr).contains("nothing to submit"),
        "{}",
        text(&submit.stderr)
    );

    // A run whose metrics are complete but that never wrote that it finished (killed before
    // its last checkpoint and model were written) is not done: it is resumed, and only it.
    std::fs::remove_file(run_a.join("finished.json")).unwrap();
    let table = text(&run(dir, &["status", "sweep"]).stdout);
    assert!(
        table
            .lines()
            .any(|l| l.starts_with("a ") && l.ends_with("stopped")),
        "{table}"
    );
    let submit = sweep(&["--resume", "--slurm", "--dry-run"]);
    assert_ok(&submit);
    let script = text(&submit.stdout);
    assert!(script.contains("#SBATCH --array=0\n"), "{script}");
    assert!(
        text(&submit.stderr).contains("(1 task(s))"),
        "{}",
        text(&submit.stderr)
    );
    let resumed = sweep(&["--resume"]);
    assert_ok(&resumed);
    assert!(run_a.join("finished.json").is_file());
    assert_eq!(metrics(&run_a).len(), episodes);
    assert_eq!(attempts(&dir.join("sweep/b/seed-0")), 1);
}

#[test]
fn force_checks_everything_first_then_deletes_only_what_the_program_wrote() {
    let tmp = tempfile::tempdir().unwrap();
    // A working directory whose path a #SBATCH line cannot hold.
    let dir = tmp.path().join("my work");
    std::fs::create_dir(&dir).unwrap();
    std::fs::write(dir.join("tiny.toml"), EXPERIMENT.replace("EPISODES", "2")).unwrap();
    let args = ["sweep", "tiny.toml", "--seeds", "0", "--out", "sweep"];
    assert_ok(&run(&dir, &args));
    let run_a = dir.join("sweep/a/seed-0");
    let notes = run_a.join("notes.txt");
    std::fs::write(&notes, "the user's own").unwrap();

    // Refused for its path before anything is deleted.
    let refused = run(&dir, &[&args[..], &["--slurm", "--force"]].concat());
    assert_user_error(&refused, &["my work", "#SBATCH"]);
    assert_eq!(metrics(&run_a).len(), 2);
    assert!(run_a.join("model.mpk").is_file() && run_a.join("finished.json").is_file());

    // Run here, --force starts the runs over and leaves the user's file alone.
    let forced = run(&dir, &[&args[..], &["--force"]].concat());
    assert_ok(&forced);
    assert_eq!(std::fs::read_to_string(&notes).unwrap(), "the user's own");
    assert_eq!(metrics(&run_a).len(), 2);
    assert_eq!(attempts(&run_a), 1, "the old train.log was not deleted");
}

#[test]
#[ignore = "long: a sweep stopped and resumed twice, about 45 s"]
fn ctrl_c_and_sigterm_stop_every_run_at_a_checkpoint_and_resume_finishes_only_the_unfinished() {
    let (tmp, file) = setup(40);
    let dir = tmp.path();
    let out = dir.join("sweep");
    let sweep = |extra: &[&str]| -> Child {
        let mut args = vec!["sweep", "tiny.toml", "--seeds", "0-1", "--out", "sweep"];
        args.extend(extra);
        spawn(dir, &args)
    };
    let run_dir = |agent: &str, seed: u64| out.join(agent).join(format!("seed-{seed}"));

    // One run at a time: a/seed-0 finishes, a/seed-1 is interrupted, the b runs never start.
    let child = sweep(&["--jobs", "1"]);
    wait_for("a/seed-1 under way", || {
        episodes_done(&run_dir("a", 1)) >= 4
    });
    signal(&child, Signal::SIGINT);
    let output = child.wait_with_output().unwrap();
    assert_ok(&output);
    let stderr = text(&output.stderr);
    assert!(stderr.contains("stopping"), "{stderr}");
    // The hint continues the same sweep, its --jobs included.
    assert!(stderr.contains("/sweep --jobs 1 --resume"), "{stderr}");
    assert_eq!(episodes_done(&run_dir("a", 0)), 40);
    let stopped = episodes_done(&run_dir("a", 1));
    assert!(stopped < 40, "{stopped}");
    assert_eq!(newest_checkpoint(&run_dir("a", 1)), stopped as u64);
    assert!(!run_dir("b", 0).join("metrics.csv").exists());
    let status = text(&run(dir, &["status", "sweep"]).stdout);
    let state = |run: &str| -> String {
        let (agent, seed) = run.split_once('/').unwrap();
        status
            .lines()
            .find(|l| {
                let words: Vec<&str> = l.split_whitespace().collect();
                words.first() == Some(&agent) && words.get(1) == Some(&seed)
            })
            .unwrap_or_else(|| panic!("no line for {run}: {status}"))
            .to_string()
    };
    assert!(state("a/0").ends_with("done"), "{status}");
    assert!(state("a/1").ends_with("stopped"), "{status}");
    assert!(state("b/0").ends_with("not started"), "{status}");

    // Two at a time (a/seed-1 and b/seed-0 first), and SIGTERM this time, as a scheduler
    // sends it.
    let child = sweep(&["--jobs", "2", "--resume"]);
    wait_for("b/seed-0 under way", || {
        episodes_done(&run_dir("b", 0)) >= 4
    });
    signal(&child, Signal::SIGTERM);
    let output = child.wait_with_output().unwrap();
    assert_ok(&output);
    assert!(text(&output.stderr).contains("SIGTERM: stopping"));
    let runs = [("a", 0), ("a", 1), ("b", 0), ("b", 1)];
    let mut interrupted = 0;
    for (agent, seed) in runs {
        let run = run_dir(agent, seed);
        if run.join("metrics.csv").exists() && episodes_done(&run) < 40 {
            assert_eq!(
                newest_checkpoint(&run),
                episodes_done(&run) as u64,
                "{agent} seed {seed}"
            );
            let log = std::fs::read_to_string(run.join("train.log")).unwrap();
            interrupted += log.matches("SIGTERM: stopping").count();
        }
    }
    assert!(interrupted >= 1, "SIGTERM stopped no run");

    // Resumed again: only the unfinished runs start, and every run ends as it would have alone.
    let before: Vec<(usize, bool)> = runs
        .iter()
        .map(|(a, s)| {
            (
                attempts(&run_dir(a, *s)),
                episodes_done(&run_dir(a, *s)) == 40,
            )
        })
        .collect();
    assert!(before[0].1, "a/seed-0 finished in the first sweep");
    let rows_before: Vec<_> = runs
        .iter()
        .map(|(a, s)| {
            let run = run_dir(a, *s);
            let rows = read_metrics(&run.join("metrics.csv")).unwrap_or_default();
            (run.clone(), rows, newest_checkpoint(&run))
        })
        .collect();
    let output = sweep(&["--resume"]).wait_with_output().unwrap();
    assert_ok(&output);
    for (run, rows, checkpoint) in &rows_before {
        assert_resumed_from(run, rows, *checkpoint);
    }
    for ((agent, seed), (attempts_before, done)) in runs.iter().zip(before) {
        let wanted = attempts_before + usize::from(!done);
        assert_eq!(
            attempts(&run_dir(agent, *seed)),
            wanted,
            "{agent} seed {seed}"
        );
    }
    for (agent, seed) in runs {
        let alone = dir.join("alone").join(agent).join(seed.to_string());
        assert_eq!(
            metrics(&run_dir(agent, seed)),
            reference(dir, &file, agent, seed, &alone),
            "{agent} seed {seed}"
        );
    }
}

#[test]
fn a_failing_run_is_reported_with_its_error_and_the_others_go_on() {
    let (tmp, _) = setup(6);
    let dir = tmp.path();
    let out = dir.join("sweep");
    // Another process "trains" b/seed-0: its run fails to start.
    let lock = RunLock::acquire(&out.join("b/seed-0")).unwrap();
    let args = [
        "sweep",
        "tiny.toml",
        "--seeds",
        "0-1",
        "--out",
        "sweep",
        "--jobs",
        "2",
    ];
    let output = run(dir, &args);
    assert_user_error(
        &output,
        &[
            "b/seed-0: FAILED (exit status 1)",
            "in use by another training process",
            "b/seed-0/train.log",
            "1 of 4 runs failed: b/seed-0",
        ],
    );
    for run in ["a/seed-0", "a/seed-1", "b/seed-1"] {
        assert_eq!(episodes_done(&out.join(run)), 6, "{run}");
    }
    let status = text(&run(dir, &["status", "sweep"]).stdout);
    assert!(
        status
            .lines()
            .any(|l| l.starts_with("b ") && l.ends_with("running")),
        "the lock is held: {status}"
    );
    // While another process holds the run, resume refuses to touch it.
    let resumed = run(dir, &[&args[..], &["--resume"]].concat());
    assert_user_error(&resumed, &["b/seed-0 is being trained by another process"]);
    drop(lock);
    let status = text(&run(dir, &["status", "sweep"]).stdout);
    assert!(
        status
            .lines()
            .any(|l| l.starts_with("b ") && l.ends_with("failed")),
        "{status}"
    );
    assert!(
        status.contains("in use by another training process"),
        "{status}"
    );

    let resumed = run(dir, &[&args[..], &["--resume"]].concat());
    assert_ok(&resumed);
    assert_eq!(episodes_done(&out.join("b/seed-0")), 6);
    let status = text(&run(dir, &["status", "sweep"]).stdout);
    assert_eq!(
        status.lines().filter(|l| l.ends_with("done")).count(),
        4,
        "{status}"
    );
}

#[test]
fn the_slurm_script_maps_each_task_to_its_run_and_trains_it() {
    let (tmp, file) = setup(6);
    let dir = tmp.path();
    let out = dir.join("sweep");
    let output = run(
        dir,
        &[
            "sweep",
            "tiny.toml",
            "--seeds",
            "0-1",
            "--out",
            "sweep",
            "--slurm",
            "--partition",
            "debug",
            "--time",
            "01:30:00",
            "--jobs",
            "3",
            "--dry-run",
        ],
    );
    assert_ok(&output);
    assert!(!out.exists(), "a dry run writes nothing");
    let script = text(&output.stdout);
    for line in [
        "#!/bin/bash",
        "#SBATCH --array=0-3%3",
        "#SBATCH --cpus-per-task=1",
        "#SBATCH --partition=debug",
        "#SBATCH --time=01:30:00",
        "#SBATCH --requeue",
        "#SBATCH --signal=B:TERM@120",
        "  0) agent=a seed=0 ;;",
        "  3) agent=b seed=1 ;;",
    ] {
        assert!(
            script.lines().any(|l| l == line),
            "no {line:?} in:\n{script}"
        );
    }
    assert!(
        script.contains(&format!(
            "#SBATCH --output={}/slurm/%A_%a.out",
            out.display()
        )),
        "{script}"
    );
    let exec = script.lines().find(|l| l.starts_with("exec ")).unwrap();
    assert!(
        exec.starts_with(&format!(
            "exec {} train --from {} --agent \"$agent\" --seed \"$seed\" --out \"$run\" --resume",
            std::fs::canonicalize(BIN).unwrap().display(),
            std::fs::canonicalize(&file).unwrap().display()
        )),
        "{exec}"
    );
    let path = dir.join("sweep.sbatch");
    std::fs::write(&path, &script).unwrap();
    let syntax = Command::new("bash").arg("-n").arg(&path).output().unwrap();
    assert!(syntax.status.success(), "{}", text(&syntax.stderr));

    // Task 3 by hand, as Slurm would run it (from another working directory).
    let elsewhere = tempfile::tempdir().unwrap();
    let task = Command::new("bash")
        .arg(&path)
        .current_dir(elsewhere.path())
        .env("SLURM_ARRAY_TASK_ID", "3")
        .env("SLURM_ARRAY_JOB_ID", "77")
        .output()
        .unwrap();
    assert!(task.status.success(), "{}", text(&task.stderr));
    let b1 = out.join("b/seed-1");
    let log = std::fs::read_to_string(b1.join("train.log")).unwrap();
    assert!(log.starts_with("== Slurm job 77_3 (restart 0)"), "{log}");
    assert_eq!(
        metrics(&b1),
        reference(dir, &file, "b", 1, &dir.join("alone"))
    );
    assert!(!out.join("a").exists(), "only task 3's run was trained");
    let bad = Command::new("bash")
        .arg(&path)
        .env("SLURM_ARRAY_TASK_ID", "4")
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(text(&bad.stderr).contains("tasks 0-3 only"));

    // Without sbatch on PATH, submitting is a clear error.
    let output = command(
        dir,
        &[
            "sweep",
            "tiny.toml",
            "--seeds",
            "0",
            "--out",
            "s2",
            "--slurm",
        ],
    )
    .env("PATH", "/nonexistent")
    .output()
    .unwrap();
    assert_user_error(&output, &["sbatch was not found", "--dry-run"]);
}

#[test]
fn a_name_that_a_slurm_script_cannot_hold_is_refused_before_any_script() {
    let (tmp, _) = setup(2);
    let dir = tmp.path();
    for name in ["my exp", "x\necho INJECTED"] {
        std::fs::write(
            dir.join(format!("{name}.toml")),
            EXPERIMENT.replace("EPISODES", "2"),
        )
        .unwrap();
        let file = format!("{name}.toml");
        let output = run(
            dir,
            &[
                "sweep",
                &file,
                "--seeds",
                "0",
                "--out",
                "out",
                "--slurm",
                "--dry-run",
            ],
        );
        assert_user_error(
            &output,
            &["cannot go into a Slurm script", "rename the file"],
        );
        assert!(output.stdout.is_empty(), "{}", text(&output.stdout));
    }
}

#[test]
fn bad_sweep_flags_are_clear_errors() {
    let (tmp, _) = setup(6);
    let dir = tmp.path();
    let sweep = |extra: &[&str]| -> Output {
        let mut args = vec!["sweep", "tiny.toml", "--out", "sweep"];
        args.extend(extra);
        run(dir, &args)
    };
    let cases: &[(&[&str], &[&str])] = &[
        (&["--seeds", "4-0"], &["--seeds 4-0", "backwards", "0-4"]),
        (&["--seeds", "0,2,0"], &["seed 0 is given twice"]),
        (&["--seeds", "0-3,3"], &["seed 3 is given twice"]),
        (&["--seeds", "x"], &["'x' is not a seed"]),
        (&["--seeds", "0-5000"], &["more than 1000 seeds"]),
        (&[], &["--seeds"]),
        (
            &["--seeds", "0", "--jobs", "0"],
            &["--jobs must be at least 1"],
        ),
        (
            &["--seeds", "0", "--resume", "--force"],
            &["--resume", "--force"],
        ),
        (
            &["--seeds", "0", "--agents", "c"],
            &["no agent 'c'", "a, b"],
        ),
        (&["--seeds", "0", "--episodes", "0"], &["episodes = 0"]),
        (&["--seeds", "0", "--max-minutes", "-1"], &["--max-minutes"]),
        (&["--seeds", "0", "--partition", "debug"], &["--slurm"]),
        (
            &["--seeds", "0", "--slurm", "--time", "90"],
            &["--time 90", "HH:MM:SS"],
        ),
        (
            &["--seeds", "0", "--slurm", "--time", "00:01:00"],
            &["shorter than 5 minutes"],
        ),
        (
            &["--seeds", "0", "--slurm", "--partition", "a b"],
            &["--partition \"a b\""],
        ),
    ];
    for (extra, wanted) in cases {
        assert_user_error(&sweep(extra), wanted);
    }
    assert!(
        !dir.join("sweep").exists(),
        "a refused sweep writes nothing"
    );
    assert_user_error(
        &run(dir, &["status", "nowhere"]),
        &["nowhere is not a directory"],
    );
    assert_user_error(&run(dir, &["status", "."]), &["holds no sweep"]);
}

#[test]
fn a_second_sweep_in_the_same_directory_is_refused_while_the_first_runs() {
    let (tmp, _) = setup(400);
    let dir = tmp.path();
    let first = spawn(
        dir,
        &[
            "sweep",
            "tiny.toml",
            "--seeds",
            "0",
            "--jobs",
            "1",
            "--out",
            "sweep",
        ],
    );
    let run_dir = dir.join("sweep/a/seed-0");
    wait_for("the first sweep's run under way", || {
        episodes_done(&run_dir) >= 2
    });
    let manifest = std::fs::read_to_string(dir.join("sweep/sweep.json")).unwrap();
    // Other seeds, so no run of the first is touched: the directory's manifest is.
    let second = run(
        dir,
        &[
            "sweep",
            "tiny.toml",
            "--seeds",
            "5-6",
            "--out",
            "sweep",
            "--resume",
        ],
    );
    let stderr = text(&second.stderr);
    assert!(!second.status.success(), "{stderr}");
    assert!(
        stderr.contains("is in use by another sweep (pid "),
        "{stderr}"
    );
    assert!(stderr.contains(&first.id().to_string()), "{stderr}");
    assert!(!dir.join("sweep/a/seed-5").exists(), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(dir.join("sweep/sweep.json")).unwrap(),
        manifest
    );
    signal(&first, Signal::SIGINT);
    assert_ok(&first.wait_with_output().unwrap());
    // Once it has ended, the same command goes ahead.
    let again = run(
        dir,
        &[
            "sweep",
            "tiny.toml",
            "--seeds",
            "5",
            "--out",
            "sweep",
            "--resume",
            "--episodes",
            "2",
        ],
    );
    assert_ok(&again);
    assert_eq!(episodes_done(&dir.join("sweep/a/seed-5")), 2);
}
