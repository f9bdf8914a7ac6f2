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

#[test]
fn threads_are_the_trajectories_of_reinforce_and_the_emulators_of_a2c_and_ppo() {
    let config = TrainingConfig::new()
        .with_trajectories_per_update(3)
        .with_num_envs(16);
    assert_eq!(config.threads(), 3);
    for algorithm in [Algorithm::A2c, Algorithm::Ppo] {
        assert_eq!(config.clone().with_algorithm(algorithm).threads(), 16);
    }
}

#[test]
fn the_convolutional_network_needs_pixels_and_autodiff_and_pixels_need_it() {
    let conv = TrainingConfig::new()
        .with_network(Network::Conv)
        .with_observation(ObservationKind::Atari)
        .with_algorithm(Algorithm::Ppo)
        .with_gradient(GradientPath::Autodiff);
    assert_eq!(conv.problems(), Vec::<String>::new());
    for algorithm in [Algorithm::A2c, Algorithm::Reinforce] {
        assert_eq!(
            conv.clone().with_algorithm(algorithm).problems(),
            Vec::<String>::new()
        );
    }
    let refused = |config: TrainingConfig, field: &str| {
        let problems = config.problems();
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(problems[0].contains(field), "{problems:?}");
    };
    refused(
        conv.clone().with_observation(ObservationKind::Difference),
        "observation = atari",
    );
    refused(
        conv.clone().with_gradient(GradientPath::Written),
        "gradient = autodiff",
    );
    refused(
        conv.clone().with_value_head(ValueHead::Separate),
        "value_head = separate",
    );
    refused(conv.clone().with_eval_every(Some(10)), "eval_every");
    refused(
        TrainingConfig::new().with_observation(ObservationKind::Atari),
        "network = conv",
    );
}

#[test]
fn no_emulators_or_no_rollout_steps_is_one_problem_alone() {
    let ppo = TrainingConfig::new().with_algorithm(Algorithm::Ppo);
    for (config, expected) in [
        (
            ppo.clone().with_num_envs(0),
            "num_envs = 0: must be within 1..=",
        ),
        (
            ppo.clone().with_rollout_steps(0),
            "rollout_steps = 0: must be at least 1",
        ),
    ] {
        let problems = config.problems();
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(problems[0].starts_with(expected), "{problems:?}");
    }
}
