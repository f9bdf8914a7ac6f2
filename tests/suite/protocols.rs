//! `report --protocols`: every model scored under each protocol's rules (the games played
//! under those rules, the run's own evaluation kept for its own), and a sweep's agents across
//! seeds per protocol; the flag's refusals.

use pixel_perfect::eval::{evaluate, SavedPolicy};
use pixel_perfect::play::ActionChoice;
use pixel_perfect::report::{write_report, ReportOptions};
use pong_env::{Protocol, RulesOverride};
use serde_json::Value;

use crate::common::{assert_ok, assert_user_error, pixel_perfect};
use crate::report::make_run;

/// The fields of an evaluation that say what was played (not when it was saved).
fn played(e: &Value) -> Vec<Value> {
    [
        "frameskip",
        "sticky_action_probability",
        "noop_max",
        "games",
        "wins",
        "mean_points_for",
        "mean_points_against",
        "mean_score",
        "frames",
    ]
    .iter()
    .map(|k| e[k].clone())
    .collect()
}

#[test]
fn each_model_is_played_under_each_protocols_rules_and_its_own_evaluation_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("agent1");
    // The paper's rules (Pong-v5's) are the run's own.
    make_run(&run, 3);
    let target = run.to_str().unwrap();
    let out = pixel_perfect(
        dir.path(),
        &[
            "report",
            target,
            "--games",
            "1",
            "--protocols",
            "v4,v5,v5-noop,v4",
        ],
    );
    assert_ok(&out);

    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("report/protocols.json")).unwrap())
            .unwrap();
    let models = json.as_array().unwrap();
    assert_eq!(models.len(), 1);
    assert_eq!(models[0]["model"], "agent1");
    let scores = models[0]["scores"].as_array().unwrap();
    let named: Vec<_> = scores.iter().map(|s| s["protocol"].clone()).collect();
    assert_eq!(
        named,
        ["v4", "v5", "v5-noop"],
        "each once, in the order asked"
    );

    let policy = SavedPolicy::load(&run).unwrap();
    for (score, protocol) in scores
        .iter()
        .zip([Protocol::V4, Protocol::V5, Protocol::V5Noop])
    {
        let expected = evaluate(&policy, protocol.rules(), 1, 0, ActionChoice::Sample, 1).unwrap();
        let expected = serde_json::to_value(expected).unwrap();
        assert_eq!(played(score), played(&expected), "{protocol:?}");
    }
    // The protocols' games differ (no-op starts, sticky actions), so a protocol's rules not
    // applied would show.
    assert_ne!(played(&scores[0]), played(&scores[1]));
    // Pong-v5 is the run's own rules: its evaluation is the report's own, eval.json.
    let own: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("eval.json")).unwrap()).unwrap();
    assert_eq!(played(&own), played(&scores[1]));
    assert!(run.join("eval-frameskip-4-sticky-0-noop-30.json").is_file());

    let md = std::fs::read_to_string(run.join("report/report.md")).unwrap();
    assert!(md.contains("## Across protocols"), "{md}");
    assert!(md.contains("| agent | v4: win rate (95% CI) | v4: score (95% CI) | v5: win rate"));
    let cell = |e: &Value| format!("{:+.2} (", e["mean_score"].as_f64().unwrap());
    let row = md
        .lines()
        .find(|l| l.starts_with("| agent1 |") && l.matches('|').count() == 8)
        .unwrap_or_else(|| panic!("no row of agent1 with three protocols: {md}"));
    let at: Vec<_> = scores.iter().map(|s| row.find(&cell(s))).collect();
    assert!(at.iter().all(Option::is_some), "{row}");
}

#[test]
fn a_sweeps_agents_are_summarised_across_seeds_per_protocol() {
    let dir = tempfile::tempdir().unwrap();
    let sweep = dir.path().join("sweep");
    for seed in [0, 1, 2] {
        make_run(&sweep.join(format!("ppo/seed-{seed}")), seed);
    }
    let options = ReportOptions {
        games: 1,
        seed: 0,
        threads: 2,
        fresh_eval: false,
        rules: RulesOverride::default(),
        protocols: vec![Protocol::V4, Protocol::V5Noop],
    };
    let out = write_report(sweep.to_str().unwrap(), &options).unwrap();
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    let protocols = &json["protocols"];
    let per_seed = protocols["per_seed"].as_array().unwrap();
    let names: Vec<_> = per_seed.iter().map(|m| m["model"].clone()).collect();
    assert_eq!(names, ["ppo/seed-0", "ppo/seed-1", "ppo/seed-2"]);
    let across = protocols["across_seeds"].as_array().unwrap();
    assert_eq!(across.len(), 2);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for (i, (a, name)) in across.iter().zip(["v4", "v5-noop"]).enumerate() {
        assert_eq!(
            (&a["agent"], &a["protocol"], &a["seeds"]),
            (&"ppo".into(), &name.into(), &3.into())
        );
        let scores: Vec<f64> = per_seed
            .iter()
            .map(|m| m["scores"][i]["mean_score"].as_f64().unwrap())
            .collect();
        let mean = scores.iter().sum::<f64>() / 3.0;
        let lowest = scores.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(
            (a["score"]["mean"].as_f64().unwrap() - mean).abs() < 1e-9,
            "{a}"
        );
        // Under 4 seeds the IQM is the mean.
        assert!(
            (a["score"]["iqm"].as_f64().unwrap() - mean).abs() < 1e-9,
            "{a}"
        );
        assert_eq!(a["lowest_score"].as_f64().unwrap(), lowest);
        let ci = &a["score"]["iqm_ci"];
        assert!(ci["low"].as_f64().unwrap() <= mean && mean <= ci["high"].as_f64().unwrap());
        let row = format!("| ppo | {name} | 3 |");
        let line = md
            .lines()
            .find(|l| l.starts_with(&row))
            .unwrap_or_else(|| panic!("{row}: {md}"));
        assert!(line.ends_with(&format!("| {lowest:+.2} |")), "{line}");
    }
}

#[test]
fn protocols_with_rules_of_ones_own_or_an_unknown_protocol_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("agent1");
    make_run(&run, 3);
    let target = run.to_str().unwrap();
    let mixed = pixel_perfect(
        dir.path(),
        &["report", target, "--protocols", "v4", "--noop-max", "3"],
    );
    assert_user_error(&mixed, &["--protocols", "--noop-max"]);
    let unknown = pixel_perfect(dir.path(), &["report", target, "--protocols", "v4,v6"]);
    assert_user_error(&unknown, &["v6", "v5-noop"]);
    // Nothing was evaluated or written.
    assert!(!run.join("report").exists());
    assert!(!run.join("eval.json").exists());
}
