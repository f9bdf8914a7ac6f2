use std::collections::HashMap;

use super::*;

#[test]
fn seeds_are_ranges_and_lists_each_once() {
    assert_eq!(parse_seeds("0-4").unwrap(), vec![0, 1, 2, 3, 4]);
    assert_eq!(parse_seeds("0,3,7").unwrap(), vec![0, 3, 7]);
    assert_eq!(parse_seeds(" 5 , 1-2 ").unwrap(), vec![5, 1, 2]);
    assert_eq!(parse_seeds("9").unwrap(), vec![9]);
    for (bad, says) in [
        ("4-0", "backwards"),
        ("0,0", "seed 0 is given twice"),
        ("0-3,2", "seed 2 is given twice"),
        ("", "empty"),
        ("1,,2", "empty"),
        ("a", "'a' is not a seed"),
        ("-1", "'-1' is not a seed: seeds are whole numbers >= 0"),
        ("-3", "'-3' is not a seed"),
        ("0-100000", "more than"),
        ("1.5", "not a seed"),
    ] {
        let message = parse_seeds(bad).unwrap_err().to_string();
        assert!(message.contains(says), "{bad}: {message}");
        assert!(message.contains("--seeds"), "{message}");
    }
}

#[test]
fn times_are_hours_minutes_seconds() {
    assert_eq!(SlurmTime::parse("01:00:00").unwrap().seconds, 3600);
    assert_eq!(
        SlurmTime::parse("2-00:30:00").unwrap().seconds,
        2 * 86_400 + 1800
    );
    assert_eq!(
        SlurmTime::parse("48:00:00").unwrap().to_string(),
        "2-00:00:00"
    );
    assert_eq!(
        SlurmTime::parse("00:05:00").unwrap().to_string(),
        "00:05:00"
    );
    for bad in [
        "1h",
        "00:04:59",
        "10:60:00",
        "1:2",
        "",
        "x-01:00:00",
        "1:00:00:00",
    ] {
        assert!(SlurmTime::parse(bad).is_err(), "{bad}");
    }
}

#[test]
fn array_specs_round_trip() {
    assert_eq!(array_spec(&[0, 1, 2, 3]), "0-3");
    assert_eq!(array_spec(&[3, 1, 5, 6, 7]), "1,3,5-7");
    assert_eq!(array_indices("1,3,5-7%2"), vec![1, 3, 5, 6, 7]);
    assert_eq!(array_indices(&array_spec(&[0, 2, 3])), vec![0, 2, 3]);
}

#[test]
fn shell_quoting_keeps_words_whole() {
    assert_eq!(shell_quote("/a/b-c.toml"), "/a/b-c.toml");
    assert_eq!(shell_quote("it's here"), r"'it'\''s here'");
    assert!(sbatch_path(Path::new("/a b")).is_err());
    assert!(check_partition("debug,gpu-1").is_ok());
    assert!(check_partition("a b").is_err());
}

#[test]
fn a_resumed_runs_frame_rate_counts_only_the_frames_played_since_the_first_look() {
    use std::io::Write;
    use std::time::Duration;

    use crate::metrics::{CsvRow, EpisodeRecord};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("metrics.csv");
    let row = |episode: u64, total_frames: u64| {
        format!("{episode},250,1000,{total_frames},-21,-0.084,0.5,0,21,{episode}.0\n")
    };
    // What a resumed run's file holds before its new episodes: three of an earlier session.
    let mut file = std::fs::File::create(&path).unwrap();
    let header = <EpisodeRecord as CsvRow>::HEADER.join(",");
    let earlier = [row(1, 1000), row(2, 2000), row(3, 3000)].concat();
    write!(file, "{header}\n{earlier}").unwrap();
    let mut tail = local::MetricsTail::new(path);
    tail.poll();
    assert_eq!(tail.episodes, 3);
    assert_eq!(tail.first.map(|(_, frames)| frames), Some(3000));
    // One new episode, 5,000 frames, seen (as the test sets the clock) 2 s after the first look.
    write!(file, "{}", row(4, 8000)).unwrap();
    file.flush().unwrap();
    tail.poll();
    let (_, frames) = tail.first.unwrap();
    let latest = tail.latest.unwrap();
    tail.first = Some((latest.checked_sub(Duration::from_secs(2)).unwrap(), frames));
    let rate = tail.frames_per_s().unwrap();
    assert!((rate - 2500.0).abs() < 1e-9, "{rate} frames/s");
}

/// A sweep of `runs` (agent, seed), with nothing else that the Slurm maps read.
fn sweep_of(runs: &[(&str, u64)]) -> Sweep {
    Sweep {
        experiment: "exp".into(),
        source: "exp.toml".into(),
        from: "/exp.toml".into(),
        agents: Vec::new(),
        seeds: Vec::new(),
        episodes: None,
        max_minutes: None,
        workdir: PathBuf::from("/"),
        runs: runs
            .iter()
            .map(|&(agent, seed)| SweepRun {
                agent: agent.into(),
                seed,
                dir: PathBuf::from(format!("{agent}/seed-{seed}")),
                episodes: 10,
                max_frames: None,
                threads: 1,
                command: Vec::new(),
            })
            .collect(),
        slurm_jobs: Vec::new(),
        dir: PathBuf::from("/sweep"),
    }
}

#[test]
fn a_jobs_tasks_are_its_own_runs_after_the_sweep_lists_other_ones() {
    // Job 7 was submitted for a/seed-0 and a/seed-1 (tasks 0 and 1); the sweep was then resumed
    // with seeds 1 and 2, which renumbered a/seed-1 to 0, and job 8 trains a/seed-2 (task 1).
    let mut sweep = sweep_of(&[("a", 1), ("a", 2)]);
    sweep.slurm_jobs = vec![
        SlurmJob {
            id: "7".into(),
            array: "0-1".into(),
            runs: vec!["a/seed-0".into(), "a/seed-1".into()],
        },
        SlurmJob {
            id: "8".into(),
            array: "1".into(),
            runs: vec!["a/seed-1".into(), "a/seed-2".into()],
        },
    ];
    let queue: HashMap<String, String> = [("7_1", "RUNNING"), ("8_1", "PENDING")]
        .into_iter()
        .map(|(t, s)| (t.to_string(), s.to_string()))
        .collect();
    let states = run_states(&sweep, &queue);
    assert_eq!(states[&0], "7_1 RUNNING", "{states:?}");
    assert_eq!(states[&1], "8_1 PENDING", "{states:?}");
    assert_eq!(
        states.len(),
        2,
        "a/seed-0 is not in the sweep now: {states:?}"
    );

    // A manifest written before the maps were kept: a task's run is the sweep's run of its
    // index.
    sweep.slurm_jobs[1].runs.clear();
    assert_eq!(run_states(&sweep, &queue)[&1], "8_1 PENDING");
    let ended = run_states(&sweep, &HashMap::new());
    assert_eq!(ended[&0], "7_1 ended");
}

#[test]
fn a_sweep_bound_by_frames_ends_when_its_frames_are_played() {
    use super::display::frames_left_seconds;
    // Two runs at 10,000 frames/s with 1 M and 3 M frames left, 2 M more waiting: 6 M frames
    // at 20,000 frames/s.
    let both = [(1_000_000, 10_000.0), (3_000_000, 10_000.0)];
    assert_eq!(frames_left_seconds(&both, 6_000_000), Some(300.0));
    // The sweep lasts at least as long as its slowest running run.
    let slow = [(1_000_000, 1_000.0), (0, 100_000.0)];
    assert_eq!(frames_left_seconds(&slow, 1_000_000), Some(1_000.0));
    // No run with a rate yet: no estimate.
    assert_eq!(frames_left_seconds(&[], 1_000_000), None);
    assert_eq!(frames_left_seconds(&[(5, 0.0)], 5), None);
}
