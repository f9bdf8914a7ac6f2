//! No input makes the experiment-file parser or the hyperparameter checks panic, and whatever
//! they accept is a config training can run.

use pixel_perfect::config::{Settings, TrainingConfig};
use pixel_perfect::experiment::parse;
use proptest::prelude::*;

const FIELDS: [&str; 13] = [
    "name",
    "episodes",
    "gamma",
    "learning_rate",
    "hidden_size",
    "max_steps",
    "baseline",
    "seed",
    "checkpoint_every",
    "frameskip",
    "sticky_action_probability",
    "unknown",
    "description",
];

/// A TOML value of any type, including the awkward ones.
fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|v| v.to_string()),
        any::<u64>().prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:?}")),
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("0".to_string()),
        Just("-1".to_string()),
        "[a-z_\\-0-9 ]{0,12}".prop_map(|s| format!("{s:?}")),
        Just("\"none\"".to_string()),
        Just("\"mean\"".to_string()),
        any::<bool>().prop_map(|b| b.to_string()),
        Just("[1, 2]".to_string()),
        Just("{ a = 1 }".to_string()),
    ]
}

fn agent_table() -> impl Strategy<Value = String> {
    proptest::collection::vec((proptest::sample::select(&FIELDS[..]), value()), 0..8).prop_map(
        |fields| {
            let mut table = String::from("[[agents]]\n");
            for (field, value) in fields {
                table.push_str(&format!("{field} = {value}\n"));
            }
            table
        },
    )
}

fn check_accepted(text: &str) {
    let accepted =
        parse("prop", "prop.toml", text).and_then(|e| e.configs(&[], &Settings::default()));
    if let Ok(agents) = accepted {
        assert!(!agents.is_empty());
        for (name, config) in &agents {
            assert!(!name.is_empty());
            assert!(
                config.problems().is_empty(),
                "accepted an invalid config: {config:?}"
            );
            assert!(config.episodes >= 1 && config.learning_rate > 0.0);
            assert!((0.0..=1.0).contains(&config.gamma));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,200}") {
        check_accepted(&text);
    }

    #[test]
    fn arbitrary_agent_tables_never_panic(tables in proptest::collection::vec(agent_table(), 0..4), description in value()) {
        let text = format!("description = {description}\n{}", tables.join("\n"));
        check_accepted(&text);
    }

    #[test]
    fn hyperparameter_checks_accept_only_what_training_can_run(
        episodes in any::<u64>(),
        gamma in any::<f64>(),
        learning_rate in any::<f64>(),
        hidden_size in any::<usize>(),
        max_steps in proptest::option::of(any::<u64>()),
        checkpoint_every in any::<u64>(),
        frameskip in any::<u32>(),
        sticky in any::<f32>(),
    ) {
        let config = TrainingConfig::new()
            .with_episodes(episodes)
            .with_gamma(gamma)
            .with_learning_rate(learning_rate)
            .with_hidden_size(hidden_size)
            .with_max_steps(max_steps)
            .with_checkpoint_every(checkpoint_every)
            .with_frameskip(frameskip)
            .with_sticky_action_probability(sticky);
        let problems = config.problems();
        let fine = episodes >= 1
            && (0.0..=1.0).contains(&gamma)
            && learning_rate > 0.0 && learning_rate.is_finite()
            && hidden_size >= 1
            && max_steps != Some(0)
            && checkpoint_every >= 1
            && frameskip >= 1
            && (0.0..=1.0).contains(&sticky);
        prop_assert_eq!(problems.is_empty(), fine, "{:?}", problems);
    }
}
