//! The command line as a user meets it: a short Pong run, evaluation of what it wrote, and
//! clear refusals of bad input.

use std::process::{Command, Output};

use crate::common::{assert_user_error, checkpoint_names, checkpoints_of, pixel_perfect};

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

const TINY: &str = r#"
description = "two tiny agents"
[[agents]]
name = "short"
episodes = 2
max_steps = 60
checkpoint_every = 1

[[agents]]
name = "baseline"
episodes = 2
max_steps = 60
baseline = "mean"
"#;

#[test]
fn a_short_experiment_writes_a_run_that_eval_loads_and_plays() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("tiny.toml"), TINY).unwrap();
    let out = pixel_perfect(dir.path(), &["experiment", "tiny.toml"]);
    assert!(out.status.success(), "{}", stderr(&out));
    for agent in ["short", "baseline"] {
        let run = dir.path().join("artifacts/tiny").join(agent);
        for file in ["config.json", "metrics.csv", "model.mpk", "model.json"] {
            assert!(run.join(file).is_file(), "{agent}: missing {file}");
        }
        let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
        let mut lines = metrics.lines();
        assert_eq!(
            lines.next().unwrap(),
            "episode,steps,episode_frames,total_frames,total_reward,mean_reward_per_step,loss,\
             agent_points,computer_points,wall_clock_s"
        );
        let rows: Vec<&str> = lines.collect();
        assert_eq!(rows.len(), 2);
        assert!(rows[0].starts_with("1,60,240,240,"), "{}", rows[0]);
    }
    // "short" checkpoints every episode, "baseline" only at the end.
    let run = |agent: &str| dir.path().join("artifacts/tiny").join(agent);
    assert_eq!(checkpoint_names(&run("short")), checkpoints_of(&[1, 2]));
    assert_eq!(checkpoint_names(&run("baseline")), checkpoints_of(&[2]));
    let config =
        std::fs::read_to_string(dir.path().join("artifacts/tiny/baseline/config.json")).unwrap();
    assert!(config.contains("\"baseline\": \"mean\""), "{config}");

    let eval = pixel_perfect(
        dir.path(),
        &[
            "eval",
            "--model",
            "artifacts/tiny/short",
            "--games",
            "2",
            "--json",
        ],
    );
    assert!(eval.status.success(), "{}", stderr(&eval));
    let result: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();
    assert_eq!(result["games"], 2);
    assert_consistent_evaluation(&result);
    // An untrained agent loses: the computer reaches 21 in both games.
    assert_eq!(result["mean_points_against"], 21.0);
    assert_eq!(
        (result["wins"].as_u64(), result["losses"].as_u64()),
        (Some(0), Some(2))
    );
    assert_eq!(result["win_rate"], 0.0);
    assert!(result["mean_score"].as_f64().unwrap() <= -1.0, "{result}");
    // The text says the same of the same games.
    let text = pixel_perfect(
        dir.path(),
        &["eval", "--model", "artifacts/tiny/short", "--games", "2"],
    );
    assert!(text.status.success(), "{}", stderr(&text));
    let number = |field: &str| result[field].as_f64().unwrap();
    let score_line = format!(
        "mean score     {:+.1} (95% CI {:+.1} to {:+.1}, Student-t over the games)",
        number("mean_score"),
        number("mean_score_low"),
        number("mean_score_high")
    );
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(text.contains(&score_line), "{score_line}\n{text}");

    // The run is there now: starting it again is refused, --resume accepts it.
    let again = pixel_perfect(dir.path(), &["experiment", "tiny.toml"]);
    assert_user_error(&again, &["already hold", "--resume", "--force"]);
    let resumed = pixel_perfect(
        dir.path(),
        &["experiment", "tiny.toml", "--resume", "--episodes", "5"],
    );
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    let metrics = std::fs::read_to_string(run("short").join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 6);
    // Of the five checkpoints "short" wrote, three of them now, the last two are kept.
    assert_eq!(checkpoint_names(&run("short")), checkpoints_of(&[4, 5]));
    assert_eq!(checkpoint_names(&run("baseline")), checkpoints_of(&[2, 5]));
}

/// The emulator's cap on a game's frames (Pong-v5's), after which a game is cut short.
const FRAME_CAP: u64 = 108_000;

/// What `eval --json` reports must hold together: a game ends when one side reaches 21, or is
/// cut by the frame cap with neither at 21; so wins and losses are the games of a side at 21,
/// the rest played to the cap, and the points add up to them.
fn assert_consistent_evaluation(result: &serde_json::Value) {
    let count = |field: &str| {
        result[field]
            .as_u64()
            .unwrap_or_else(|| panic!("{field} missing: {result}"))
    };
    let number = |field: &str| {
        result[field]
            .as_f64()
            .unwrap_or_else(|| panic!("{field} missing: {result}"))
    };
    let (games, wins, losses, frames) = (
        count("games"),
        count("wins"),
        count("losses"),
        count("frames"),
    );
    assert!(wins + losses <= games, "{result}");
    let cut = games - wins - losses;
    assert!(
        frames >= cut * FRAME_CAP,
        "{cut} games neither won nor lost, yet only {frames} frames: {result}"
    );
    assert_eq!(number("win_rate"), wins as f64 / games as f64, "{result}");
    assert!(
        number("win_rate_low") <= number("win_rate")
            && number("win_rate") <= number("win_rate_high"),
        "{result}"
    );
    // The score is the points for minus against, a mean of whole points within [-21, 21],
    // inside its interval.
    let score = number("mean_score");
    let points = number("mean_points_for") - number("mean_points_against");
    assert!((score - points).abs() < 1e-9, "{result}");
    let (low, high) = (number("mean_score_low"), number("mean_score_high"));
    assert!(
        (-21.0..=score).contains(&low) && (score..=21.0).contains(&high),
        "{result}"
    );
    // Sums of whole points: 21 in each game the side won, at most 20 in the others.
    for (field, won) in [("mean_points_for", wins), ("mean_points_against", losses)] {
        let points = number(field) * games as f64;
        assert!(
            (points - points.round()).abs() < 1e-6,
            "{field} is no mean of whole points: {result}"
        );
        let points = points.round() as u64;
        assert!(
            points >= 21 * won && points <= 21 * won + 20 * (games - won),
            "{field}: {points} points in all with {won} games to 21: {result}"
        );
    }
}

#[test]
fn training_that_blows_up_is_a_clear_error_and_writes_no_policy() {
    // A learning rate beyond f32 (allowed: it is a positive number) makes the first step's
    // parameters infinite or NaN.
    let dir = tempfile::tempdir().unwrap();
    let out = pixel_perfect(
        dir.path(),
        &[
            "train",
            "--episodes",
            "3",
            "--max-steps",
            "60",
            "--learning-rate",
            "1e39",
            "--out",
            "run",
        ],
    );
    assert_user_error(
        &out,
        &[
            "episode 1: a parameter of the policy became infinite or NaN",
            "no checkpoint had been written yet",
            "smaller learning rate",
        ],
    );
    assert_eq!(out.status.code(), Some(1));
    let run = dir.path().join("run");
    assert!(!run.join("model.mpk").exists());
    assert!(checkpoint_names(&run).is_empty());
}

#[test]
fn an_unknown_experiment_lists_those_available() {
    let dir = tempfile::tempdir().unwrap();
    let out = pixel_perfect(dir.path(), &["experiment", "exp9"]);
    assert_user_error(&out, &["exp9", "exp1", "exp2", "agent4"]);
}

#[test]
fn a_malformed_experiment_file_names_the_file_the_line_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "typo.toml",
            "[[agents]]\nname = \"a\"\n\nmax_step = 5\n",
            &["typo.toml", "line 4", "max_step"][..],
        ),
        (
            "type.toml",
            "[[agents]]\nname = \"a\"\ngamma = \"high\"\n",
            &["type.toml", "line 3", "gamma"][..],
        ),
        (
            "syntax.toml",
            "[[agents]\nname = \"a\"\n",
            &["syntax.toml", "line 1"][..],
        ),
        (
            "none.toml",
            "description = \"x\"\nagents = []\n",
            &["none.toml", "no agents"][..],
        ),
    ];
    for (file, text, wanted) in cases {
        std::fs::write(dir.path().join(file), text).unwrap();
        let out = pixel_perfect(dir.path(), &["experiment", file]);
        assert_user_error(&out, wanted);
    }
}

#[test]
fn impossible_hyperparameters_are_refused_before_training_starts() {
    let dir = tempfile::tempdir().unwrap();
    let bad = "[[agents]]\nname = \"a\"\nepisodes = 0\nlearning_rate = -1.0\ngamma = 1.5\n";
    std::fs::write(dir.path().join("bad.toml"), bad).unwrap();
    let out = pixel_perfect(dir.path(), &["experiment", "bad.toml"]);
    assert_user_error(&out, &["bad.toml", "episodes", "learning_rate", "gamma"]);
    for args in [
        &["train", "--episodes", "0"][..],
        &["train", "--learning-rate", "0"][..],
        &["train", "--gamma", "-0.1"][..],
        &["experiment", "exp1", "--episodes", "0"][..],
    ] {
        assert_user_error(&pixel_perfect(dir.path(), args), &["must be"]);
    }
    // The rules of evaluation games are checked before any model or run is read.
    for (args, wanted) in [
        (
            &["report", "nothing", "--sticky-action-probability", "1.5"][..],
            "--sticky-action-probability 1.5: must be within [0, 1]",
        ),
        (
            &["eval", "--model", "nothing", "--frameskip", "0"][..],
            "--frameskip 0: must be within 1..=64",
        ),
        (
            &[
                "record",
                "--model",
                "nothing",
                "--out",
                "a.gif",
                "--noop-max",
                "31",
            ][..],
            "--noop-max 31: must be at most 30",
        ),
        (
            &["train", "--noop-max", "31"][..],
            "noop_max = 31: must be at most 30",
        ),
    ] {
        assert_user_error(&pixel_perfect(dir.path(), args), &[wanted]);
    }
    assert!(
        !dir.path().join("artifacts").exists(),
        "nothing may be written"
    );
}

#[test]
fn eval_of_a_missing_or_corrupt_model_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    assert_user_error(
        &pixel_perfect(dir.path(), &["eval", "--model", "nothing"]),
        &["no model at nothing", "no such file", "model.safetensors"],
    );
    std::fs::create_dir(dir.path().join("empty")).unwrap();
    assert_user_error(
        &pixel_perfect(dir.path(), &["eval", "--model", "empty"]),
        &[
            "no model at empty",
            "holds none",
            "model.mpk",
            "model.safetensors",
        ],
    );
    std::fs::write(dir.path().join("model.mpk"), b"not a model").unwrap();
    std::fs::write(
        dir.path().join("model.json"),
        r#"{"input_size":6400,"hidden_size":200,"num_actions":2}"#,
    )
    .unwrap();
    let refused = pixel_perfect(dir.path(), &["eval", "--model", "model.mpk"]);
    assert_user_error(&refused, &["model.mpk is damaged or not a record"]);
    // Not Burn's guess that its format changed since an old release.
    assert!(!stderr(&refused).contains("0.14"), "{}", stderr(&refused));
}

#[test]
fn a_missing_report_path_is_named_once() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-runs");
    let missing = missing.display().to_string();
    let refused = pixel_perfect(dir.path(), &["report", &missing]);
    assert_user_error(&refused, &["no runs at"]);
    assert_eq!(
        stderr(&refused).matches(missing.as_str()).count(),
        1,
        "{}",
        stderr(&refused)
    );
    // A bare name may be an experiment's, under artifacts/: both places are named.
    let refused = pixel_perfect(dir.path(), &["report", "exp9"]);
    assert_user_error(&refused, &["'exp9'", "artifacts/exp9"]);
}

#[cfg(unix)]
#[test]
fn a_closed_pipe_ends_a_command_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;
    // The reading end is closed before the program prints (as `| head -1` does once it has
    // its line): the program must end as Unix tools do, not panic.
    let mut child = Command::new(env!("CARGO_BIN_EXE_pixel-perfect"))
        .arg("list")
        .env_remove("RUST_BACKTRACE")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let output = child.wait_with_output().unwrap();
    let text = stderr(&output);
    assert!(
        !text.contains("panicked") && !text.contains("Broken pipe"),
        "{text}"
    );
    assert!(
        output.status.success() || output.status.signal() == Some(13),
        "{:?}: {text}",
        output.status
    );
}

#[test]
#[ignore = "long: the full bench, about 4 minutes"]
fn bench_json_has_every_figure_and_bad_seconds_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let output = pixel_perfect(dir.path(), &["bench", "--seconds", "1", "--json"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    for key in [
        "emulator_frames_per_s",
        "environment_frames_per_s",
        "training_frames_per_s",
        "parallel_training_frames_per_s",
        "parallel_over_one_agent",
        "batched_over_one_trajectory",
        "eval_games",
        "eval_per_core_ratio",
        "peak_resident_mb",
    ] {
        let value = report[key].as_f64().unwrap_or_else(|| panic!("no {key}"));
        assert!(value > 0.0 && value.is_finite(), "{key} = {value}");
    }
    let training = report["training"].as_array().unwrap();
    assert_eq!(training.len(), 3, "one figure per paper config");
    for t in training {
        let ratio = t["ratio_to_emulator"].as_f64().unwrap();
        // Training cannot outrun the emulator it runs on by much, nor should it crawl.
        assert!(ratio > 0.2 && ratio < 1.5, "{t}");
    }
    for bad in ["0", "0.5", "-1", "nan"] {
        assert_user_error(
            &pixel_perfect(dir.path(), &["bench", &format!("--seconds={bad}")]),
            &["--seconds"],
        );
    }
}
