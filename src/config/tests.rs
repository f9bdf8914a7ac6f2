use super::*;

#[test]
fn a_config_saved_by_an_older_version_reads_with_defaults_for_new_fields() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("config.json");
    std::fs::write(
        &path,
        r#"{"episodes": 7, "gamma": 0.5, "baseline": "mean", "max_steps": 1000}"#,
    )
    .unwrap();
    let config = TrainingConfig::read(&path).unwrap();
    let expected = TrainingConfig::new()
        .with_episodes(7)
        .with_gamma(0.5)
        .with_baseline(Baseline::Mean)
        .with_max_steps(Some(1000));
    assert_eq!(config, expected);
    std::fs::write(&path, r#"{"episodes": "many"}"#).unwrap();
    assert!(TrainingConfig::read(&path).is_err());
}
