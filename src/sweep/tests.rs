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
