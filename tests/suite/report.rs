//! `report` and `record` on a small run made by hand: the statistics against hand-computed
//! values, the win rates and scores as evaluated (and evaluated again when saved by an older
//! version), and every image and GIF decodes at its expected size.

use std::path::Path;
use std::process::Command;

use burn::backend::NdArray;
use burn::config::Config;
use model::PolicyConfig;
use pixel_perfect::config::TrainingConfig;
use pixel_perfect::report::{model_digest, write_report, ReportOptions};
use pong_env::RulesOverride;

const METRICS: &str = "episode,steps,episode_frames,total_frames,total_reward,mean_reward_per_step,loss,agent_points,computer_points,wall_clock_s
1,100,400,400,-21.0,-0.21,-10.0,0,21,1.5
2,100,400,800,-19.0,-0.19,-20.0,2,21,3.0
3,100,400,1200,-17.0,-0.17,-30.0,4,21,4.5
4,100,400,1600,-15.0,-0.15,-60.0,6,21,6.0
";

/// A run of four episodes with its config (of `seed`) and a model drawn from `seed + 100`.
pub(crate) fn make_run(dir: &Path, seed: u64) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("metrics.csv"), METRICS).unwrap();
    TrainingConfig::new()
        .with_seed(seed)
        .save(dir.join("config.json"))
        .unwrap();
    PolicyConfig::new()
        .init::<NdArray>(seed + 100, &Default::default())
        .save(&dir.join("model"))
        .unwrap();
}

/// The report's options for one game of seed 0 on one thread under `rules`, reading saved
/// evaluations.
fn one_game(rules: RulesOverride) -> ReportOptions {
    ReportOptions {
        games: 1,
        seed: 0,
        threads: 1,
        fresh_eval: false,
        rules,
        protocols: Vec::new(),
    }
}

fn png_size(path: &Path) -> (u32, u32) {
    image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_luma8()
        .dimensions()
}

#[test]
fn the_report_has_hand_computed_statistics_and_images_of_the_right_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("exp");
    make_run(&root.join("agent1"), 1);
    make_run(&root.join("agent2"), 2);
    let options = ReportOptions {
        games: 2,
        seed: 0,
        threads: 2,
        fresh_eval: false,
        rules: RulesOverride::default(),
        protocols: Vec::new(),
    };
    let out = write_report(root.to_str().unwrap(), &options).unwrap();

    // Total reward -21, -19, -17, -15: mean -18, squared deviations 9+1+1+9 = 20, sample
    // variance 20/3, std 2.582, SEM 2.582/2 = 1.291. Loss -10, -20, -30, -60: mean -30,
    // deviations 400+100+0+900 = 1400, variance 466.67, std 21.602, SEM 10.801.
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("| agent1 | total reward | 4 | -18.00 | 6.67 | 2.58 | 1.29 | -3.95 | 21.45 | 4.63 | 0.03 |"), "{md}");
    assert!(
        md.contains("| agent2 | loss | 4 | -30.00 | 466.67 | 21.60 | 10.80 | -231.95 |"),
        "{md}"
    );
    let table: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("table1.json")).unwrap()).unwrap();
    assert!((table[0][2]["variance"].as_f64().unwrap() - 1400.0 / 3.0).abs() < 1e-9);

    for curve in ["total_reward", "loss"] {
        assert_eq!(png_size(&out.join(format!("{curve}.png"))), (1000, 600));
        let svg = std::fs::read_to_string(out.join(format!("{curve}.svg"))).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.contains("agent2") && svg.trim_end().ends_with("</svg>")
        );
        assert!(md.contains(&format!("({curve}.png)")));
    }
    let mut weight_images = 0;
    for entry in std::fs::read_dir(&out).unwrap().flatten() {
        let name = entry.file_name().into_string().unwrap();
        if name.ends_with("_all.png") {
            assert_eq!(png_size(&entry.path()), (20 * 82, 10 * 82));
        } else if name.starts_with("weights_") || name.starts_with("change_") {
            assert_eq!(png_size(&entry.path()), (320, 320));
            weight_images += 1;
        } else {
            continue;
        }
        assert!(md.contains(&format!("({name})")), "{name} is not linked");
    }
    assert_eq!(
        weight_images,
        2 * 2 * 2,
        "two units, raw and change, per agent"
    );
    // The win-rate table: 2 games each, the win rate and score of the evaluation saved,
    // training time and frames from the metrics.
    for agent in ["agent1", "agent2"] {
        let saved = saved_evaluation(&root.join(agent));
        assert_eq!(saved["games"], 2);
        let row = format!(
            "| {agent} | 2 | {} | {} | {:.2} / {:.2} | 0 h 00 min | 4 | 1600 |",
            win_rate_with_interval(&saved),
            score_with_interval(&saved),
            number(&saved, "mean_points_for"),
            number(&saved, "mean_points_against"),
        );
        assert!(md.contains(&row), "{row}\n{md}");
    }
    assert!(
        md.contains("| 0 h 00 min | 4 | 1600 | 12 h 29 min | ~28% | 79861221 |"),
        "{md}"
    );
}

#[test]
fn a_report_under_other_rules_plays_them_and_keeps_the_runs_own_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("agent1");
    make_run(&run, 1);
    let own_out = write_report(run.to_str().unwrap(), &one_game(RulesOverride::default())).unwrap();
    let own = std::fs::read_to_string(run.join("eval.json")).unwrap();
    assert_eq!(own_out.file_name().unwrap(), "report");
    let field = RulesOverride {
        frameskip: None,
        sticky_action_probability: Some(0.0),
        noop_max: Some(30),
    };
    let out = write_report(run.to_str().unwrap(), &one_game(field)).unwrap();
    assert_eq!(out.file_name().unwrap(), "report-sticky-0-noop-30");
    assert_eq!(
        std::fs::read_to_string(run.join("eval.json")).unwrap(),
        own,
        "the evaluation under the run's own rules stays as it was"
    );
    let text = std::fs::read_to_string(run.join("eval-frameskip-4-sticky-0-noop-30.json"))
        .expect("the evaluation under the rules asked for is saved beside it");
    let saved: serde_json::Value = serde_json::from_str(&text).unwrap();
    let own: serde_json::Value = serde_json::from_str(&own).unwrap();
    assert_eq!(
        (
            &saved["frameskip"],
            &saved["sticky_action_probability"],
            &saved["noop_max"]
        ),
        (
            &serde_json::json!(4),
            &serde_json::json!(0.0),
            &serde_json::json!(30)
        )
    );
    assert_eq!(
        (&own["sticky_action_probability"], &own["noop_max"]),
        (&serde_json::json!(0.25), &serde_json::json!(0))
    );
    assert_ne!(
        saved["frames"], own["frames"],
        "other rules play other games"
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains(
            "played under sticky actions 0, up to 30 no-op frames at each start in place of each \
             run's own rules"
        ),
        "{md}"
    );
    let row = format!(
        "| agent1 | 1 | {} | {} |",
        win_rate_with_interval(&saved),
        score_with_interval(&saved),
    );
    assert!(md.contains(&row), "{row}\n{md}");
    let own_md = std::fs::read_to_string(own_out.join("report.md")).unwrap();
    assert!(own_md.contains("under its run's own rules"), "{own_md}");
    // Under the run's own rules asked for by name, the report is the run's own.
    let same = RulesOverride {
        frameskip: Some(4),
        sticky_action_probability: Some(0.25),
        noop_max: Some(0),
    };
    write_report(run.to_str().unwrap(), &one_game(same)).unwrap();
    let files: Vec<_> = std::fs::read_dir(&run)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().into_string().unwrap())
        .filter(|f| f.starts_with("eval"))
        .collect();
    assert_eq!(files.len(), 2, "{files:?}");
}

/// The evaluation saved beside a run, checked to hold together: its score is the points for
/// minus against (an untrained agent loses, so it is below 0), within its interval.
fn saved_evaluation(run: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(run.join("eval.json")).expect("the evaluation is saved");
    let saved: serde_json::Value = serde_json::from_str(&text).unwrap();
    let score = number(&saved, "mean_score");
    let points = number(&saved, "mean_points_for") - number(&saved, "mean_points_against");
    assert!((score - points).abs() < 1e-9 && score < 0.0, "{saved}");
    let (low, high) = (
        number(&saved, "mean_score_low"),
        number(&saved, "mean_score_high"),
    );
    assert!(
        (-21.0..=score).contains(&low) && (score..=21.0).contains(&high),
        "{saved}"
    );
    saved
}

fn number(value: &serde_json::Value, key: &str) -> f64 {
    value[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no {key} in {value}"))
}

/// The win rate as the report writes it, such as `52.0% (40.0-64.0%)`.
fn win_rate_with_interval(e: &serde_json::Value) -> String {
    let percent = |key| 100.0 * number(e, key);
    format!(
        "{:.1}% ({:.1}-{:.1}%)",
        percent("win_rate"),
        percent("win_rate_low"),
        percent("win_rate_high")
    )
}

/// The score as the report writes it, such as `+6.20 (+4.90 to +7.50)`.
fn score_with_interval(e: &serde_json::Value) -> String {
    format!(
        "{:+.2} ({:+.2} to {:+.2})",
        number(e, "mean_score"),
        number(e, "mean_score_low"),
        number(e, "mean_score_high")
    )
}

#[test]
fn an_evaluation_saved_before_the_score_was_recorded_is_made_again() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("agent1");
    make_run(&run, 1);
    // eval.json as the report saved it before: of this model, these rules and options, but
    // without the score (and claiming a win, which an untrained agent does not make).
    let older = serde_json::json!({
        "model_sha256": model_digest(&run).unwrap(), "frameskip": 4, "sticky_action_probability": 0.25,
        "games": 1, "seed": 0, "wins": 1, "losses": 0, "win_rate": 1.0,
        "win_rate_low": 0.21, "win_rate_high": 1.0,
        "mean_points_for": 21.0, "mean_points_against": 3.0,
    });
    std::fs::write(run.join("eval.json"), older.to_string()).unwrap();
    let options = one_game(RulesOverride::default());
    let out = write_report(run.to_str().unwrap(), &options).unwrap();
    let saved = saved_evaluation(&run);
    assert_eq!(
        (saved["games"].as_u64(), saved["wins"].as_u64()),
        (Some(1), Some(0))
    );
    assert!(saved["frames"].as_u64().unwrap() > 1000, "{saved}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert_eq!(saved["win_rate"], 0.0);
    let row = format!(
        "| agent1 | 1 | {} | {} |",
        win_rate_with_interval(&saved),
        score_with_interval(&saved),
    );
    assert!(md.contains(&row), "{row}\n{md}");
}

#[test]
fn a_saved_evaluation_goes_with_its_model_when_copied_and_not_to_another_model() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("agent1");
    make_run(&run, 1);
    // An evaluation of this model that no untrained agent would make (one game won 21-3), so
    // that its being read rather than made again shows in the report.
    let claimed = serde_json::json!({
        "model_sha256": model_digest(&run).unwrap(), "frameskip": 4,
        "sticky_action_probability": 0.25, "games": 1, "seed": 0, "wins": 1, "losses": 0,
        "win_rate": 1.0, "win_rate_low": 0.21, "win_rate_high": 1.0,
        "mean_points_for": 21.0, "mean_points_against": 3.0, "mean_score": 18.0,
        "mean_score_low": 18.0, "mean_score_high": 18.0, "frames": 12_345,
    });
    std::fs::write(run.join("eval.json"), claimed.to_string()).unwrap();
    // The run copied elsewhere, as a clone of the repository has it: same bytes, another
    // modification time.
    let copy = dir.path().join("copy/agent1");
    std::fs::create_dir_all(&copy).unwrap();
    for entry in std::fs::read_dir(&run).unwrap() {
        let path = entry.unwrap().path();
        std::fs::copy(&path, copy.join(path.file_name().unwrap())).unwrap();
    }
    let later = std::time::SystemTime::now() + std::time::Duration::from_secs(3600);
    std::fs::File::options()
        .write(true)
        .open(copy.join("model.mpk"))
        .unwrap()
        .set_modified(later)
        .unwrap();
    let options = one_game(RulesOverride::default());
    write_report(copy.to_str().unwrap(), &options).unwrap();
    let read = |dir: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).unwrap()).unwrap()
    };
    assert_eq!(read(&copy), claimed, "the copy's evaluation was made again");

    // Another model in its place (same file name, other weights): evaluated again.
    PolicyConfig::new()
        .init::<NdArray>(7, &Default::default())
        .save(&copy.join("model"))
        .unwrap();
    write_report(copy.to_str().unwrap(), &options).unwrap();
    let made = saved_evaluation(&copy);
    assert_eq!(made["wins"], 0, "{made}");
    assert!(made["frames"].as_u64().unwrap() > 1000, "{made}");
    assert_eq!(made["model_sha256"], model_digest(&copy).unwrap().as_str());
}

/// A run of `episodes` episodes, one every `seconds_each` of training, episode i scoring i and
/// ending at 100,000 i frames; and its evaluations (seconds, "sampled"/"greedy", win rate,
/// score), each of 10 games, the score's interval from 3 below it to 2 above.
fn write_timed_run(
    dir: &Path,
    episodes: u64,
    seconds_each: f64,
    evaluations: &[(f64, &str, f64, f64)],
) {
    write_timed_metrics(dir, episodes, seconds_each);
    let mut evals = String::from("episode,total_frames,wall_clock_s,actions,games,wins,losses,win_rate,mean_points_for,mean_points_against,mean_score,mean_score_low,mean_score_high\n");
    for (t, actions, rate, score) in evaluations {
        let wins = (rate * 10.0).round();
        evals += &format!(
            "1,1,{t},{actions},10,{wins},{},{rate},{},{},{score},{},{}\n",
            10.0 - wins,
            10.5 + score / 2.0,
            10.5 - score / 2.0,
            score - 3.0,
            score + 2.0,
        );
    }
    std::fs::write(dir.join("evaluations.csv"), evals).unwrap();
}

/// As [`write_timed_run`], with `evaluations.csv` as runs wrote it before the score was
/// recorded: 20 points for and 19 against in every evaluation.
fn write_older_timed_run(
    dir: &Path,
    episodes: u64,
    seconds_each: f64,
    evaluations: &[(f64, &str, f64)],
) {
    write_timed_metrics(dir, episodes, seconds_each);
    let mut evals = String::from("episode,total_frames,wall_clock_s,actions,games,wins,losses,win_rate,mean_points_for,mean_points_against\n");
    for (t, actions, rate) in evaluations {
        let wins = (rate * 10.0).round();
        evals += &format!(
            "1,1,{t},{actions},10,{wins},{},{rate},20.0,19.0\n",
            10.0 - wins
        );
    }
    std::fs::write(dir.join("evaluations.csv"), evals).unwrap();
}

fn write_timed_metrics(dir: &Path, episodes: u64, seconds_each: f64) {
    std::fs::create_dir_all(dir).unwrap();
    let mut metrics = String::from("episode,steps,episode_frames,total_frames,total_reward,mean_reward_per_step,loss,agent_points,computer_points,wall_clock_s\n");
    for i in 1..=episodes {
        metrics += &format!(
            "{i},100,400,{},{i}.0,0.1,1.0,21,0,{}\n",
            100_000 * i,
            seconds_each * i as f64
        );
    }
    std::fs::write(dir.join("metrics.csv"), metrics).unwrap();
}

#[test]
fn the_progress_table_reads_every_run_at_the_same_training_times() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("cmp");
    write_timed_run(
        &root.join("slow"),
        200,
        3.5,
        &[
            (250.0, "sampled", 0.2, -4.0),
            (250.0, "greedy", 0.5, 1.5),
            (550.0, "sampled", 0.6, 3.5),
        ],
    );
    write_timed_run(&root.join("quick"), 50, 2.0, &[]);
    write_older_timed_run(&root.join("older"), 100, 3.5, &[(200.0, "sampled", 0.3)]);
    let options = ReportOptions {
        games: 2,
        seed: 0,
        threads: 1,
        fresh_eval: false,
        rules: RulesOverride::default(),
        protocols: Vec::new(),
    };
    let out = write_report(root.to_str().unwrap(), &options).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    // After 300 s: episodes 1-85 (3.5 s each), mean of 1..85 = 43, frames 8.5 M, the 250 s
    // evaluation. After 600 s: episodes 1-171, the last 100 are 72..171 (mean 121.5).
    assert!(
        md.contains("| 0 h 05 min | slow | 85 | 8.5 M | 43.00 | 20% (10) | -4.00 |"),
        "{md}"
    );
    assert!(
        md.contains("| 0 h 10 min | slow | 171 | 17.1 M | 121.50 | 60% (10) | +3.50 |"),
        "{md}"
    );
    // `older`'s evaluation has no score column: its score is 20 - 19 points. It stopped at
    // 350 s, more than a minute before 10 minutes.
    assert!(
        md.contains("| 0 h 05 min | older | 85 | 8.5 M | 43.00 | 30% (10) | +1.00 |"),
        "{md}"
    );
    assert!(
        md.contains("| 0 h 10 min | older | - | - | - | - | - |"),
        "{md}"
    );
    // `quick` stopped at 100 s: nothing to read at 5 or 10 minutes.
    assert!(
        md.contains("| 0 h 05 min | quick | - | - | - | - | - |"),
        "{md}"
    );
    assert!(!md.contains("0 h 15 min"), "{md}");
    for curve in [
        "total_reward_by_time",
        "total_reward_by_frames",
        "win_rate_by_time",
        "win_rate_by_frames",
        "score_by_time",
        "score_by_frames",
    ] {
        assert_eq!(png_size(&out.join(format!("{curve}.png"))), (1000, 600));
        assert!(
            md.contains(&format!("({curve}.png)")),
            "{curve} is not linked"
        );
    }
    let svg = std::fs::read_to_string(out.join("win_rate_by_time.svg")).unwrap();
    assert!(svg.contains("slow (sampled)") && svg.contains("slow (greedy)"));
    // The score's curves: a band under each of `slow`'s (its rows have intervals), none under
    // `older`'s (its rows have none).
    let svg = std::fs::read_to_string(out.join("score_by_time.svg")).unwrap();
    for name in ["slow (sampled)", "slow (greedy)", "older (sampled)"] {
        assert!(svg.contains(name), "{name}");
    }
    assert_eq!(
        svg.matches("<polygon").count(),
        2,
        "a band per curve of slow"
    );
}

#[test]
fn record_writes_a_gif_that_decodes_at_the_scaled_size() {
    let dir = tempfile::tempdir().unwrap();
    make_run(&dir.path().join("run"), 3);
    let out = Command::new(env!("CARGO_BIN_EXE_pixel-perfect"))
        .args([
            "record",
            "--model",
            "run",
            "--out",
            "game.gif",
            "--max-steps",
            "300",
            "--scale",
            "3",
        ])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let file = std::fs::File::open(dir.path().join("game.gif")).unwrap();
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(file).unwrap();
    assert_eq!((decoder.width(), decoder.height()), (160 * 3, 210 * 3));
    let mut frames = 0;
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert!(frame.left + frame.width <= 480 && frame.top + frame.height <= 630);
        frames += 1;
    }
    assert_eq!(frames, 300);

    let bad = Command::new(env!("CARGO_BIN_EXE_pixel-perfect"))
        .args(["record", "--model", "run", "--out", "game.png"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains(".gif"));
}
