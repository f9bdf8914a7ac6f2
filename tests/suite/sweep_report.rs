//! `report` on a sweep made by hand (`<agent>/seed-<S>/`, runs without training, each with an
//! evaluation saved so that no game is played): Table I per seed and pooled, the win rates and
//! scores per seed and across seeds, the curves of the reward and of the score during training
//! (where their grids end and their values), and the images' sizes.

use std::path::Path;
use std::process::Command;

use burn::backend::NdArray;
use burn::config::Config;
use model::PolicyConfig;
use pixel_perfect::config::TrainingConfig;
use pixel_perfect::eval::rules_of_model;
use pixel_perfect::report::model_digest;

/// A seed's run: episode i scores `rewards[i - 1]` (its loss ten times that), ends at
/// i * `seconds` of training and i * `frames` emulator frames; a model and an evaluation of
/// 10 games with `wins` won and these mean points, the score's interval from 1.5 below to 2.5
/// above; and the evaluations during training at (seconds, frames) scoring this much with
/// sampled actions (and 21 with greedy ones, which the curves leave out).
struct Seed {
    rewards: &'static [f64],
    seconds: f64,
    frames: u64,
    wins: u64,
    points: (f64, f64),
    evaluations: &'static [(f64, u64, f64)],
}

fn make_seed(dir: &Path, seed: u64, s: &Seed) {
    std::fs::create_dir_all(dir).unwrap();
    let mut metrics = String::from("episode,steps,episode_frames,total_frames,total_reward,mean_reward_per_step,loss,agent_points,computer_points,wall_clock_s\n");
    for (i, r) in (1u64..).zip(s.rewards) {
        metrics += &format!(
            "{i},100,{},{},{r},0.0,{},0,21,{}\n",
            s.frames,
            s.frames * i,
            10.0 * r,
            s.seconds * i as f64
        );
    }
    std::fs::write(dir.join("metrics.csv"), metrics).unwrap();
    TrainingConfig::new()
        .with_seed(seed)
        .save(dir.join("config.json"))
        .unwrap();
    save_model(dir, seed + 100, s.wins, s.points);
    write_evaluations(dir, s.evaluations);
}

/// A model drawn from `init_seed` in `dir` (a run or a snapshot of one), with an evaluation of
/// 10 games saved for it: `wins` won, these mean points, the score's interval from 1.5 below
/// to 2.5 above.
fn save_model(dir: &Path, init_seed: u64, wins: u64, points: (f64, f64)) {
    PolicyConfig::new()
        .init::<NdArray>(init_seed, &Default::default())
        .save(&dir.join("model"))
        .unwrap();
    let digest = model_digest(dir).unwrap();
    let (rules, _) = rules_of_model(dir).unwrap().unwrap();
    let mut saved = serde_json::to_value(rules).unwrap();
    let rate = wins as f64 / 10.0;
    let score = points.0 - points.1;
    for (key, value) in [
        ("model_sha256", digest.into()),
        ("games", 10.into()),
        ("seed", 0.into()),
        ("wins", wins.into()),
        ("losses", (10 - wins).into()),
        ("win_rate", rate.into()),
        ("win_rate_low", (rate / 2.0).into()),
        ("win_rate_high", ((rate + 1.0) / 2.0).into()),
        ("mean_points_for", points.0.into()),
        ("mean_points_against", points.1.into()),
        ("mean_score", score.into()),
        ("mean_score_low", (score - 1.5).into()),
        ("mean_score_high", (score + 2.5).into()),
        ("frames", 30_000.into()),
    ] {
        saved[key] = value;
    }
    std::fs::write(dir.join("eval.json"), saved.to_string()).unwrap();
}

/// A snapshot of the run in `run` at `minute`, taken at `elapsed_s` after `episodes`, with a
/// model and its evaluation: `wins` of 10 won, these points.
fn make_snapshot(
    run: &Path,
    minute: f64,
    elapsed_s: f64,
    episodes: u64,
    wins: u64,
    points: (f64, f64),
) {
    let dir = run.join(format!("snapshots/minute-{minute}"));
    std::fs::create_dir_all(&dir).unwrap();
    save_model(&dir, 1000 + episodes, wins, points);
    let info = serde_json::json!({
        "minute": minute,
        "episodes": episodes,
        "total_frames": episodes * 250_000,
        "elapsed_s": elapsed_s,
    });
    std::fs::write(dir.join("snapshot.json"), info.to_string()).unwrap();
}

/// `evaluations.csv` of the sampled evaluations (seconds, frames, score), each followed by a
/// greedy one scoring 21.
fn write_evaluations(dir: &Path, evaluations: &[(f64, u64, f64)]) {
    if evaluations.is_empty() {
        return;
    }
    let mut csv = String::from("episode,total_frames,wall_clock_s,actions,games,wins,losses,win_rate,mean_points_for,mean_points_against,mean_score,mean_score_low,mean_score_high\n");
    for (i, (seconds, frames, score)) in (1u64..).zip(evaluations) {
        let (points_for, against) = (10.5 + score / 2.0, 10.5 - score / 2.0);
        csv += &format!(
            "{i},{frames},{seconds},sampled,10,0,10,0.0,{points_for},{against},{score},{},{}\n",
            score - 3.0,
            score + 3.0
        );
        csv += &format!("{i},{frames},{seconds},greedy,10,10,0,1.0,21.0,0.0,21.0,21.0,21.0\n");
    }
    std::fs::write(dir.join("evaluations.csv"), csv).unwrap();
}

/// agent1: three seeds of different lengths in episodes, time and frames, each with two
/// evaluations during training; agent2: five seeds, whose win rates' IQM (0.6) differs from
/// their mean (0.56), without evaluations during training; a seed not started yet.
fn make_sweep(root: &Path) {
    let agent1 = [
        (
            1,
            &[-21.0, -19.0, -17.0, -15.0][..],
            30.0,
            1_000_000,
            1,
            (5.0, 21.0),
            &[(30.0, 1_000_000, -10.0), (90.0, 3_000_000, -6.0)][..],
        ),
        (
            2,
            &[-20.0, -18.0][..],
            90.0,
            1_500_000,
            2,
            (10.0, 21.0),
            &[(60.0, 500_000, -8.0), (120.0, 1_500_000, -2.0)][..],
        ),
        (
            3,
            &[-21.0, -21.0, -21.0][..],
            60.0,
            600_000,
            6,
            (21.0, 15.0),
            &[(30.0, 600_000, -4.0), (150.0, 1_200_000, 4.0)][..],
        ),
    ];
    for (seed, rewards, seconds, frames, wins, points, evaluations) in agent1 {
        let s = Seed {
            rewards,
            seconds,
            frames,
            wins,
            points,
            evaluations,
        };
        make_seed(&root.join(format!("agent1/seed-{seed}")), seed, &s);
    }
    // agent1's snapshots: at 1 minute, seeds 1, 2 and 3 won 2, 4 and 9 of 10, scoring -8,
    // +1 and +12; at 2 minutes only seed-1 has one.
    for (seed, wins, points) in [
        (1, 2, (13.0, 21.0)),
        (2, 4, (20.0, 19.0)),
        (3, 9, (21.0, 9.0)),
    ] {
        make_snapshot(
            &root.join(format!("agent1/seed-{seed}")),
            1.0,
            63.0,
            2,
            wins,
            points,
        );
    }
    make_snapshot(&root.join("agent1/seed-1"), 2.0, 120.0, 4, 5, (21.0, 18.0));
    for (seed, wins) in [(1, 0), (2, 5), (3, 6), (4, 7), (10, 10)] {
        let s = Seed {
            rewards: &[-21.0, -20.0],
            seconds: 60.0,
            frames: 1_000_000,
            wins,
            points: (wins as f64, 21.0),
            evaluations: &[],
        };
        make_seed(&root.join(format!("agent2/seed-{seed}")), seed, &s);
    }
    std::fs::create_dir_all(root.join("agent2/seed-11")).unwrap();
    std::fs::write(
        root.join("agent2/seed-11/metrics.csv"),
        "episode,steps,episode_frames,total_frames,total_reward,mean_reward_per_step,loss,agent_points,computer_points,wall_clock_s\n",
    )
    .unwrap();
    std::fs::create_dir_all(root.join("notes")).unwrap();
}

fn png_size(path: &Path) -> (u32, u32) {
    image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_luma8()
        .dimensions()
}

fn report(cwd: &Path, target: &str) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_pixel-perfect"))
        .args(["report", target, "--games", "10"])
        .current_dir(cwd)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        !stderr.contains("evaluating"),
        "no game is played: {stderr}"
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn a_sweep_is_reported_per_seed_and_across_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("artifacts/sweeps/exp");
    make_sweep(&root);
    let printed = report(dir.path(), "sweeps/exp");
    assert!(
        printed.contains("artifacts/sweeps/exp/report/report.md"),
        "{printed}"
    );
    let out = root.join("report");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();

    assert!(
        md.contains("- agent1: seeds 1, 2, 3\n- agent2: seeds 1, 2, 3, 4, 10\n"),
        "{md}"
    );
    assert!(md.contains("seed-11 (no complete episode yet)"), "{md}");
    table_i(&md);
    win_rates(&md, &out);
    // Episodes: seed-2 of agent1 ends first, at episode 2; time: seed-1 at 4 x 30 s = 2 min;
    // frames: seed-3 at 3 x 0.6 M.
    for line in [
        "Against episodes: the grid ends at episode 2 for agent1 (where seed-2 ends), at episode 2 for agent2 (where seed-1 ends).",
        "Against training time: the grid ends at 2.0 min for agent1 (where seed-1 ends), at 2.0 min for agent2 (where seed-1 ends).",
        "Against emulator frames: the grid ends at 1.80 M frames for agent1 (where seed-3 ends), at 2.00 M frames for agent2 (where seed-1 ends).",
    ] {
        assert!(md.contains(line), "{line}\n{md}");
    }
    for curve in [
        "total_reward",
        "total_reward_by_time",
        "total_reward_by_frames",
    ] {
        assert_eq!(png_size(&out.join(format!("{curve}.png"))), (1000, 600));
        let svg = std::fs::read_to_string(out.join(format!("{curve}.svg"))).unwrap();
        assert!(svg.contains("agent1 (3 seeds)") && svg.contains("agent2 (5 seeds)"));
        assert!(svg.contains("<polygon"), "a band is drawn");
        assert!(
            md.contains(&format!("({curve}.png) ([SVG]({curve}.svg))")),
            "{md}"
        );
    }

    curves(&out);
    loss_and_weights(&md, &out);
    score_curves(&md, &out);
    at_training_times(&md, &out);

    // Made again, the report is the same: the bootstrap is seeded. The sweep's folder given
    // as a path reads the same sweep.
    let sweep = std::fs::read_to_string(out.join("sweep.json")).unwrap();
    report(dir.path(), "sweeps/exp");
    assert_eq!(md, std::fs::read_to_string(out.join("report.md")).unwrap());
    report(dir.path(), root.to_str().unwrap());
    assert_eq!(
        sweep,
        std::fs::read_to_string(out.join("sweep.json")).unwrap()
    );
}

/// agent1's snapshots evaluated at 1 and 2 minutes, across the seeds that have them (three
/// seeds: the intervals run from the lowest to the highest), and no target reached by runs of
/// fewer than 100 games.
fn at_training_times(md: &str, out: &Path) {
    for row in [
        "| agent1 | 1 | 3 | 50.0% (20.0-90.0%) | 50.0% (20.0-90.0%) | +1.67 (-8.00 to +12.00) | +1.67 (-8.00 to +12.00) |",
        "| agent1 | 2 | 1 | 50.0% (50.0-50.0%) | 50.0% (50.0-50.0%) | +3.00 (+3.00 to +3.00) | +3.00 (+3.00 to +3.00) |",
        "| agent1 | 1 | 3 | 1.05 | 2 | 500000 | 90.0% (45.0-95.0%) | +12.00 (+10.50 to +14.50) |",
        "| agent2 | 10 | fewer than 100 games | fewer than 100 games |",
    ] {
        assert!(md.contains(row), "{row}\n{md}");
    }
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("milestones.json")).unwrap())
            .unwrap();
    let marks = saved["at_training_times"].as_array().unwrap();
    // agent2 has no snapshots.
    assert_eq!(marks.len(), 2);
    assert!(marks.iter().all(|m| m["agent"] == "agent1"));
    assert_eq!(marks[0]["minute"], 1.0);
    assert_eq!(marks[0]["seeds"].as_array().unwrap().len(), 3);
    assert_eq!(saved["targets"].as_array().unwrap().len(), 8);
}

/// agent1's seeds: rewards -21, -19, -17, -15 (mean -18, sample variance 20/3, std 2.58, SEM
/// 1.29); -20, -18 (mean -19, variance 2, std 1.41, SEM 1); -21 three times (no spread).
/// Pooled, the nine: sum -173, mean -19.22; sum of squares 3363 - 173^2 / 9 = 37.56, variance
/// 37.56 / 8 = 4.69, std 2.17, SEM 2.17 / 3 = 0.72. The losses are ten times the rewards.
fn table_i(md: &str) {
    for row in [
        "| agent1 | seed-1 | total reward | 4 | -18.00 | 6.67 | 2.58 | 1.29 | -3.95 | 21.45 | 4.63 | 0.03 |",
        "| agent1 | seed-2 | total reward | 2 | -19.00 | 2.00 | 1.41 | 1.00 | -3.95 |",
        "| agent1 | seed-3 | total reward | 3 | -21.00 | 0.00 | 0.00 | 0.00 | -3.95 |",
        "| agent1 | pooled (3 seeds) | total reward | 9 | -19.22 | 4.69 | 2.17 | 0.72 | -3.95 | 21.45 | 4.63 | 0.03 |",
        "| agent1 | pooled (3 seeds) | loss | 9 | -192.22 | 469.44 | 21.67 | 7.22 | -130.51 | 64041.91 | 253.07 | 1.79 |",
        // -21, -20 in each of five seeds: mean -20.5, variance 10 x 0.25 / 9 = 0.28.
        "| agent2 | pooled (5 seeds) | total reward | 10 | -20.50 | 0.28 | 0.53 | 0.17 | -3.54 |",
    ] {
        assert!(md.contains(row), "{row}\n{md}");
    }
}

/// agent1's seeds won 1, 2 and 6 of 10 and scored -16, -11, +6: with three seeds the IQM is
/// the mean (30%, -7), and each seed drawn three times over has chance 1/27 (370 of 10,000
/// resamples, more than the 250 below the 2.5% quantile): the intervals run from the lowest
/// seed to the highest. agent2's five won 0, 5, 6, 7, 10: mean 56%, IQM (5 + 6 + 7) / 30 =
/// 60%; scores -21, -16, -15, -14, -11: mean -15.4, IQM -15.
fn win_rates(md: &str, out: &Path) {
    for row in [
        "| agent1 | 3 | 30.0% (10.0-60.0%) | 30.0% (10.0-60.0%) | -7.00 (-16.00 to +6.00) | -7.00 (-16.00 to +6.00) | ~28% |",
        "| agent1 | 3 | 10 | 60.0% (30.0-80.0%) | +6.00 (+4.50 to +8.50) | 21.00 / 15.00 | 0 h 03 min | 3 | 1800000 |",
        "| agent2 | 10 | 10 | 100.0% (50.0-100.0%) | -11.00 (-12.50 to -8.50) | 10.00 / 21.00 |",
    ] {
        assert!(md.contains(row), "{row}\n{md}");
    }
    assert!(
        md.contains("trim_mean(x, 0.25)") && md.contains("10000 resamples"),
        "{md}"
    );
    let sweep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    let agent2 = &sweep["agents"][1];
    assert_eq!(agent2["agent"], "agent2");
    let close = |v: &serde_json::Value, x: f64| (v.as_f64().unwrap() - x).abs() < 1e-9;
    let (w, s) = (&agent2["win_rate"], &agent2["score"]);
    assert!(close(&w["mean"], 0.56) && close(&w["iqm"], 0.6), "{w}");
    assert!(close(&s["mean"], -15.4) && close(&s["iqm"], -15.0), "{s}");
    // Each seed's score with its interval over the games, as evaluated.
    let seed10 = &agent2["seeds"][4];
    assert_eq!(seed10["seed"], 10);
    for (key, want) in [("score", -11.0), ("score_low", -12.5), ("score_high", -8.5)] {
        assert!(close(&seed10[key], want), "{key}: {seed10}");
    }
    for (stat, ci, within) in [
        ("mean", "mean_ci", (0.0, 1.0)),
        ("iqm", "iqm_ci", (0.0, 1.0)),
    ] {
        let (low, high) = (
            w[ci]["low"].as_f64().unwrap(),
            w[ci]["high"].as_f64().unwrap(),
        );
        let value = w[stat].as_f64().unwrap();
        assert!(
            within.0 < low && low < value && value < high && high < within.1,
            "{w}"
        );
    }
    assert_eq!(sweep["resamples"], 10_000);
}

/// agent1 against training time: its seeds' smoothed rewards are -21, -20, -19, -18 at 0.5, 1,
/// 1.5 and 2 min (seed-1), -20, -19 (the mean of -20 and -18) at 1.5 and 3 min (seed-2), -21
/// at 1, 2 and 3 min (seed-3). The grid runs from 1.5 min (seed-2's start) to 2 min (seed-1's
/// end): at 1.5 the mean of -19, -20, -21 is -20; at 2 seed-2 is interpolated to
/// -20 + 0.5 / 1.5 = -19.67, and the mean of -18, -19.67, -21 is -19.56. Each seed drawn three times over is in
/// more than 2.5% of the resamples: the band runs from the lowest seed to the highest.
fn curves(out: &Path) {
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep_curves.json")).unwrap())
            .unwrap();
    let curve = saved
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["figure"] == "total_reward_by_time" && c["agent"] == "agent1")
        .unwrap();
    let at = |key: &str, i: usize| curve[key][i].as_f64().unwrap();
    let n = curve["x"].as_array().unwrap().len();
    assert_eq!(n, 500);
    let seed2 = -20.0 + 0.5 / 1.5;
    for (i, x, mean, low, high) in [
        (0, 1.5, -20.0, -21.0, -19.0),
        (n - 1, 2.0, (-18.0 + seed2 - 21.0) / 3.0, -21.0, -18.0),
    ] {
        for (key, want) in [("x", x), ("mean", mean), ("low", low), ("high", high)] {
            assert!(
                (at(key, i) - want).abs() < 1e-9,
                "{key}[{i}] = {}, not {want}",
                at(key, i)
            );
        }
    }
    assert_eq!(curve["seeds"], 3);
}

/// Figure 4 across seeds: each episode's loss is 10 times its reward, so the loss's curve is
/// the reward's, ten times over. Figure 3 for every seed, side by side in one folder.
fn loss_and_weights(md: &str, out: &Path) {
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep_curves.json")).unwrap())
            .unwrap();
    let curve = |figure: &str| {
        saved
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["figure"] == figure && c["agent"] == "agent2")
            .unwrap_or_else(|| panic!("no {figure} curve"))
            .clone()
    };
    let (loss, reward) = (curve("loss"), curve("total_reward"));
    for key in ["mean", "low", "high"] {
        let (l, r) = (
            loss[key].as_array().unwrap(),
            reward[key].as_array().unwrap(),
        );
        assert_eq!(l.len(), r.len());
        for (l, r) in l.iter().zip(r) {
            assert!((l.as_f64().unwrap() - 10.0 * r.as_f64().unwrap()).abs() < 1e-6);
        }
    }
    assert_eq!(png_size(&out.join("loss.png")), (1000, 600));
    assert!(
        md.contains("The loss against episodes (Figure 4): the grid ends at episode 2 for agent1"),
        "{md}"
    );
    assert!(md.contains("(loss.png) ([SVG](loss.svg))"), "{md}");
    assert!(md.contains("## First-layer weights (Figure 3)"), "{md}");
    for run in ["agent1_seed-1", "agent1_seed-3", "agent2_seed-10"] {
        let grid = format!("weights_{run}_all.png");
        assert!(out.join(&grid).is_file(), "{grid}");
        assert!(md.contains(&format!("[{grid}]({grid})")), "{md}");
    }
}

/// agent1's sampled evaluations against training time: seed-1 scores -10 and -6 at 0.5 and
/// 1.5 min, seed-2 -8 and -2 at 1 and 2 min, seed-3 -4 and +4 at 0.5 and 2.5 min. The grid
/// runs from 1 min (seed-2's first) to 1.5 min (seed-1's last): at 1 min the seeds are at -8,
/// -8 and -4 + 0.5 / 2 x 8 = -2 (mean -6); at 1.5 min at -6, -8 + 0.5 x 6 = -5 and 0 (mean
/// -11/3). With three seeds the band runs from the lowest seed to the highest (see
/// `curves`). Against frames seed-3 evaluates last first, at 1.2 M. agent2 made no
/// evaluation during training: no curve.
fn score_curves(md: &str, out: &Path) {
    for line in [
        "Score against training time: the grid ends at 1.5 min for agent1 (where seed-1 ends), nowhere for agent2 (a seed made no evaluation, or their evaluations do not overlap).",
        "Score against emulator frames: the grid ends at 1.20 M frames for agent1 (where seed-3 ends), nowhere for agent2",
    ] {
        assert!(md.contains(line), "{line}\n{md}");
    }
    for curve in ["score_by_time", "score_by_frames"] {
        assert_eq!(png_size(&out.join(format!("{curve}.png"))), (1000, 600));
        let svg = std::fs::read_to_string(out.join(format!("{curve}.svg"))).unwrap();
        assert!(
            svg.contains("agent1 (3 seeds)") && !svg.contains("agent2 (5 seeds)"),
            "{curve}"
        );
        assert!(svg.contains("<polygon"), "a band is drawn");
        assert!(
            md.contains(&format!("({curve}.png) ([SVG]({curve}.svg))")),
            "{md}"
        );
    }
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep_curves.json")).unwrap())
            .unwrap();
    let figures = saved.as_array().unwrap();
    let curve = figures
        .iter()
        .find(|c| c["figure"] == "score_by_time" && c["agent"] == "agent1")
        .unwrap();
    assert!(!figures
        .iter()
        .any(|c| c["figure"] == "score_by_time" && c["agent"] == "agent2"));
    let at = |key: &str, i: usize| curve[key][i].as_f64().unwrap();
    let n = curve["x"].as_array().unwrap().len();
    assert_eq!(n, 500);
    for (i, x, mean, low, high) in [
        (0, 1.0, -6.0, -8.0, -2.0),
        (n - 1, 1.5, -11.0 / 3.0, -6.0, 0.0),
    ] {
        for (key, want) in [("x", x), ("mean", mean), ("low", low), ("high", high)] {
            assert!(
                (at(key, i) - want).abs() < 1e-9,
                "{key}[{i}] = {}, not {want}",
                at(key, i)
            );
        }
    }
}

/// A seed's run of the paper's conclusions: `rewards` as (episodes, total reward) blocks, the
/// loss `loss_scale` times the reward, `frames` per episode, and a model evaluated over 10
/// games (`wins` won, these points).
fn make_paper_seed(
    dir: &Path,
    seed: u64,
    rewards: &[(u64, f64)],
    loss_scale: f64,
    frames: u64,
    wins: u64,
    points: (f64, f64),
) {
    std::fs::create_dir_all(dir).unwrap();
    let mut metrics = String::from("episode,steps,episode_frames,total_frames,total_reward,mean_reward_per_step,loss,agent_points,computer_points,wall_clock_s\n");
    let per_episode = rewards.iter().flat_map(|(n, r)| (0..*n).map(move |_| *r));
    for (i, r) in (1u64..).zip(per_episode) {
        metrics += &format!(
            "{i},100,{frames},{},{r},0.0,{},0,21,{}\n",
            frames * i,
            loss_scale * r,
            i as f64
        );
    }
    std::fs::write(dir.join("metrics.csv"), metrics).unwrap();
    TrainingConfig::new()
        .with_seed(seed)
        .save(dir.join("config.json"))
        .unwrap();
    save_model(dir, seed + 100, wins, points);
}

/// `results/` as the reproduction leaves it: `exp1/` with agents 1 and 2, `exp2/` with agent
/// 3, two seeds each, and a folder of exported agents beside them, reported as one sweep.
#[test]
fn a_folder_of_sweeps_checks_the_papers_conclusions() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("results");
    // agent 1 scores -16 and -14 over its games (10% and 20% won), agent 2 +11 and +9.
    for (seed, wins, points) in [(0, 1, (5.0, 21.0)), (1, 2, (7.0, 21.0))] {
        let run = root.join(format!("exp1/agent1/seed-{seed}"));
        make_paper_seed(&run, seed, &[(150, -20.0)], 10.0, 1000, wins, points);
    }
    // Agent 2: 100 episodes at -20, 100 at -10, 100 at 0, 1,000 frames each. Agent 3: 100 at
    // -20, then +2, 1,500 frames each, its loss 1x its reward (agent 2's 10x).
    for (seed, against) in [(0, 10.0), (1, 12.0)] {
        let run = root.join(format!("exp1/agent2/seed-{seed}"));
        let rewards = [(100, -20.0), (100, -10.0), (100, 0.0)];
        make_paper_seed(&run, seed, &rewards, 10.0, 1000, 9, (21.0, against));
        let run = root.join(format!("exp2/agent3/seed-{seed}"));
        make_paper_seed(
            &run,
            seed,
            &[(100, -20.0), (200, 2.0)],
            1.0,
            1500,
            9,
            (21.0, 5.0),
        );
    }
    let exported = root.join("agents/some-agent");
    std::fs::create_dir_all(&exported).unwrap();
    TrainingConfig::new()
        .save(exported.join("config.json"))
        .unwrap();
    save_model(&exported, 7, 5, (20.0, 20.0));
    report(dir.path(), root.to_str().unwrap());
    let out = root.join("report");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("- agent1: seeds 0, 1\n- agent2: seeds 0, 1\n- agent3: seeds 0, 1\n"),
        "{md}"
    );
    // The paper's Table I is matched by agent name across the sweeps.
    assert!(
        md.contains("| agent3 | pooled (2 seeds) | loss | 600 |"),
        "{md}"
    );
    assert!(md.contains("| -9.52 | 263.11 | 16.22 | 0.11 |"), "{md}");
    // Every cell beside the paper's: agent 3's loss has mean -16/3, (-16/3 + 9.52) / 9.52 =
    // +44.0%, and variance 580,800 / 9 / 599 = 107.74, 59.1% below 263.11.
    assert!(
        md.contains("| agent3 | loss | -5.33 (-9.52, +44.0%) | 107.74 (263.11, -59.1%) |"),
        "{md}"
    );

    let sweep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    let c = &sweep["paper_conclusions"];
    let near = |v: &serde_json::Value, want: f64| {
        let got = v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"));
        assert!((got - want).abs() < 1e-9, "{got} != {want}");
    };

    // 1. Scores -15 against +10 on average; with two seeds the intervals are the seeds' range.
    let beats = &c["agent2_beats_agent1"];
    near(&beats["agent1_score"], -15.0);
    near(&beats["agent2_score"], 10.0);
    near(&beats["agent1_interval"]["low"], -16.0);
    near(&beats["agent2_interval"]["high"], 11.0);
    near(&beats["agent1_win_rate"], 0.15);
    assert_eq!(beats["holds"], true);
    assert_eq!(beats["intervals_overlap"], false);
    assert!(md.contains("1. *Agent 2 beats agent 1* (the paper: 95% of games won against 28%). **Holds**. Final models over whole games (mean over the seeds, 95% bootstrap interval over the seeds): agent 2 scores +10.00 (+9.00 to +11.00) and wins 90.0%, agent 1 -15.00 (-16.00 to -14.00) and 15.0%."), "{md}");

    // 2. Both start at -20 (episode 100) and agent 2 ends at 0: the level is -2. Agent 2's
    // trailing mean at episode i > 200 is -10 (300 - i) / 100, -2 at 280; agent 3's at
    // 100 < i <= 200 is (22 i - 4200) / 100, -1.96 at 182 and -2.18 at 181.
    let sooner = &c["agent3_sooner"];
    near(&sooner["start"], -20.0);
    near(&sooner["agent2_final"], 0.0);
    near(&sooner["agent3_final"], 2.0);
    near(&sooner["level"], -2.0);
    near(&sooner["agent2_episodes"], 280.0);
    near(&sooner["agent3_episodes"], 182.0);
    near(&sooner["agent2_frames"], 280_000.0);
    near(&sooner["agent3_frames"], 273_000.0);
    assert_eq!(sooner["agent3"][1]["episode"], 182);
    assert_eq!(sooner["holds"], true);
    assert!(md.contains("that is -2.00. Agent 3 gets there in 182 episodes and 0.27 M frames on average over its seeds, agent 2 in 280 episodes and 0.28 M frames: 98 episodes sooner and 0.01 M frames sooner."), "{md}");
    assert!(md.contains("   | agent3 | 1 | 182 | 273000 |"), "{md}");

    // 3 and 4. Pooled over 600 episodes each: agent 2's rewards deviate by 10 on 400 of them
    // (variance 40,000 / 599, the loss's 100 times that); agent 3's mean is -16/3, the
    // squared deviations 200 (44/3)^2 + 400 (22/3)^2 = 580,800 / 9.
    let variance = &c["agent3_lower_variance"];
    near(&variance["agent2_reward"], 40_000.0 / 599.0);
    near(&variance["agent3_loss"], 580_800.0 / 9.0 / 599.0);
    near(&variance["loss_ratio"], 580_800.0 / 36_000_000.0);
    near(&variance["paper_loss_ratio"], 263.11 / 165_097.0);
    near(
        &variance["reward_reduction"],
        1.0 - 580_800.0 / 9.0 / 40_000.0,
    );
    assert_eq!(variance["loss_holds"], true);
    assert_eq!(variance["reward_holds"], false);
    assert!(
        md.contains("**Holds** (a small fraction: under 10%): 107.74 against 6677.80, 1.61%"),
        "{md}"
    );
    assert!(md.contains("**Does not hold**: 107.74 against 66.78, 61.3% larger (a seed of agent 3 against a seed of agent 2: 161.3% to 161.3% of its variance)"), "{md}");
}

/// Two sweeps that both hold an agent of one name: each is named with its sweep, and neither
/// is taken for the paper's agent of that name.
#[test]
fn agents_of_one_name_in_two_sweeps_are_told_apart() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("sweeps");
    for sweep in ["a", "b"] {
        let run = root.join(format!("{sweep}/agent1/seed-0"));
        make_paper_seed(&run, 0, &[(3, -21.0)], 1.0, 1000, 0, (0.0, 21.0));
    }
    report(dir.path(), root.to_str().unwrap());
    let md = std::fs::read_to_string(root.join("report/report.md")).unwrap();
    assert!(
        md.contains("- a/agent1: seeds 0\n- b/agent1: seeds 0\n"),
        "{md}"
    );
    assert!(
        md.contains(
            "| a/agent1 | seed-0 | loss | 3 | -21.00 | 0.00 | 0.00 | 0.00 | - | - | - | - |"
        ),
        "{md}"
    );
    assert!(!md.contains("conclusions, checked"), "{md}");
}
