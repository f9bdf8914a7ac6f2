//! Evaluation plays the games a seed names, whatever the threads, under the rules the agent was
//! trained with, and scores them; a run whose evaluations were written before the score was
//! recorded resumes; and what extending a batched run does.

use std::path::Path;
use std::process::{Command, Output};

use burn::backend::NdArray;
use model::PolicyConfig;
use pixel_perfect::eval::evaluate;
use pixel_perfect::metrics::{read_rows, EvaluationRecord};
use pixel_perfect::play::ActionChoice;
use pong_env::GameRules;

const BIN: &str = env!("CARGO_BIN_EXE_pixel-perfect");

fn pixel_perfect(dir: &Path, args: &[&str]) -> Output {
    let output = Command::new(BIN)
        .args(args)
        .current_dir(dir)
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

fn json(output: &Output) -> serde_json::Value {
    serde_json::from_slice(&output.stdout).unwrap()
}

#[test]
fn the_same_seed_gives_the_same_games_on_any_number_of_threads() {
    let policy = PolicyConfig::new()
        .init::<NdArray>(4, &Default::default())
        .weights();
    let games = |threads| {
        evaluate(
            &policy,
            GameRules::default(),
            3,
            11,
            ActionChoice::Sample,
            threads,
        )
        .unwrap()
    };
    let one = games(1);
    assert_eq!(one.games, 3);
    assert!(one.frames > 3 * 1000, "whole games were played: {one:?}");
    // An untrained agent loses by some points; the score is the points for minus against,
    // inside its interval.
    let points = one.mean_points_for - one.mean_points_against;
    assert!((one.mean_score - points).abs() < 1e-9, "{one:?}");
    assert!(one.mean_score <= -1.0, "{one:?}");
    let (low, high) = (one.mean_score_low, one.mean_score_high);
    assert!(
        (-21.0..=one.mean_score).contains(&low) && (one.mean_score..=21.0).contains(&high),
        "{one:?}"
    );
    // Every point is counted once in the streaks: each game's first point, then each point by
    // the one before it; the lost ones add up to the points against.
    let (n, s) = (one.games as f64, one.streaks);
    let points = (n * (one.mean_points_for + one.mean_points_against)).round();
    let after = (s.points_after_lost + s.points_after_won) as f64;
    assert_eq!(after, points - n, "{one:?}");
    let lost = (s.first_points_lost + s.lost_after_lost + s.lost_after_won) as f64;
    assert_eq!(lost, (n * one.mean_points_against).round(), "{one:?}");
    assert!(s.lost_after_lost > 0 && s.lost_after_lost <= s.points_after_lost);
    assert_eq!(games(2), one);
    assert_eq!(games(3), one);
    // Another seed plays other games (so the equality above says something).
    let other = evaluate(
        &policy,
        GameRules::default(),
        3,
        12,
        ActionChoice::Sample,
        2,
    )
    .unwrap();
    assert_ne!(other.frames, one.frames);
}

#[test]
fn an_agent_is_evaluated_under_the_rules_it_was_trained_with() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    pixel_perfect(
        d,
        &[
            "train",
            "--episodes",
            "1",
            "--max-steps",
            "20",
            "--frameskip",
            "2",
            "--sticky-action-probability",
            "0.5",
            "--hidden-size",
            "8",
            "--out",
            "run",
        ],
    );
    let eval = |model: &str, extra: &[&str]| {
        let mut args = vec!["eval", "--model", model, "--games", "2", "--json"];
        args.extend(extra);
        json(&pixel_perfect(d, &args))
    };
    let trained = eval("run", &[]);
    assert_eq!(trained["frameskip"], 2);
    assert_eq!(trained["sticky_action_probability"], 0.5);
    // The same record elsewhere, without its run's config: Pong-v5's rules, other games.
    std::fs::create_dir(d.join("copy")).unwrap();
    for file in ["model.mpk", "model.json"] {
        std::fs::copy(d.join("run").join(file), d.join("copy").join(file)).unwrap();
    }
    let alone = eval("copy/model.mpk", &[]);
    assert_eq!(alone["frameskip"], 4);
    assert_eq!(alone["sticky_action_probability"], 0.25);
    assert_ne!(alone["frames"], trained["frames"]);
    // Flags set the rules: the copy under the run's rules plays the run's games.
    let flagged = eval(
        "copy/model.mpk",
        &["--frameskip", "2", "--sticky-action-probability", "0.5"],
    );
    assert_eq!(flagged, trained);
    // A checkpoint's record finds its run's config two folders up.
    let checkpoint = "run/checkpoints/episode-00000001/model.mpk";
    assert_eq!(eval(checkpoint, &[])["frameskip"], 2);
}

/// `train` of a small agent, two trajectories per update, into `dir/run`; its stderr.
fn train_batched(dir: &Path, episodes: &str, resume: bool) -> String {
    let mut args = vec![
        "train",
        "--episodes",
        episodes,
        "--max-steps",
        "10",
        "--hidden-size",
        "8",
        "--trajectories-per-update",
        "2",
        "--out",
        "run",
    ];
    if resume {
        args.push("--resume");
    }
    String::from_utf8_lossy(&pixel_perfect(dir, &args).stderr).into_owned()
}

#[test]
fn extending_a_run_that_ended_on_a_partial_batch_says_it_is_a_run_of_its_own() {
    let partial = tempfile::tempdir().unwrap();
    train_batched(partial.path(), "3", false);
    let extended = train_batched(partial.path(), "6", true);
    assert!(
        extended.contains("last update of 1 trajectories instead of 2")
            && extended.contains("will not match"),
        "{extended}"
    );
    // A run that ended on a whole batch extends without a word.
    let whole = tempfile::tempdir().unwrap();
    train_batched(whole.path(), "4", false);
    assert!(!train_batched(whole.path(), "6", true).contains("warning"));
}

#[test]
fn a_run_whose_evaluations_have_no_score_columns_resumes_and_adds_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let train = |episodes: &str, resume: bool| {
        let mut args = vec![
            "train",
            "--episodes",
            episodes,
            "--max-steps",
            "20",
            "--hidden-size",
            "8",
            "--eval-every",
            "1",
            "--eval-games",
            "2",
            "--out",
            "run",
        ];
        if resume {
            args.push("--resume");
        }
        pixel_perfect(d, &args);
    };
    train("1", false);
    // evaluations.csv as runs wrote it before the score was recorded: its first ten columns.
    let path = d.join("run/evaluations.csv");
    let older: String = std::fs::read_to_string(&path)
        .unwrap()
        .lines()
        .map(|line| line.split(',').take(10).collect::<Vec<_>>().join(",") + "\n")
        .collect();
    assert!(older.starts_with("episode,") && older.contains(",mean_points_against\n"));
    std::fs::write(&path, &older).unwrap();

    train("2", true);
    let rows: Vec<EvaluationRecord> = read_rows(&path).unwrap();
    let episodes: Vec<(u64, &str)> = rows
        .iter()
        .map(|r| (r.episode, r.actions.as_str()))
        .collect();
    assert_eq!(
        episodes,
        [(1, "sampled"), (1, "greedy"), (2, "sampled"), (2, "greedy")]
    );
    for r in &rows {
        let points = r.mean_points_for - r.mean_points_against;
        assert!((r.mean_score - points).abs() < 1e-9, "{r:?}");
        assert!(r.mean_score < 0.0, "an untrained agent loses: {r:?}");
    }
    // The older rows kept their score but have no interval; the new ones have both.
    let text = std::fs::read_to_string(&path).unwrap();
    let header = text.lines().next().unwrap();
    assert!(
        header.ends_with(",mean_points_against,mean_score,mean_score_low,mean_score_high"),
        "{text}"
    );
    assert!(
        rows[..2].iter().all(|r| r.mean_score_low.is_none()),
        "{text}"
    );
    for r in &rows[2..] {
        let (low, high) = (r.mean_score_low.unwrap(), r.mean_score_high.unwrap());
        assert!((low..=high).contains(&r.mean_score), "{r:?}");
    }
}
