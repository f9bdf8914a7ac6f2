//! No input makes the experiment-file parser or the hyperparameter checks panic, and whatever
//! they accept is a config training can run. The fields and their kinds of values come from
//! the config itself, so a new setting is covered without touching this file.

use crate::common::{train_in, Lights};
use clap::Args;
use pixel_perfect::config::{Network, Settings, TrainingConfig};
use pixel_perfect::experiment::parse;
use pixel_perfect::run_dir::StartMode;
use proptest::prelude::*;
use serde_json::Value;

/// Every key an agent's table may hold, and a few it may not.
fn fields() -> Vec<&'static str> {
    let mut fields = vec!["name", "unknown", "description"];
    fields.extend(Settings::FIELDS);
    fields
}

/// A TOML value of any type, including the awkward ones, and the config's enum values.
fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|v| v.to_string()),
        any::<u64>().prop_map(|v| v.to_string()),
        (0u64..300).prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:?}")),
        (0.0f64..1.5).prop_map(|v| format!("{v:?}")),
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("0".to_string()),
        Just("-1".to_string()),
        "[a-z_\\-0-9 ]{0,12}".prop_map(|s| format!("{s:?}")),
        proptest::sample::select(vec![
            "none",
            "mean",
            "frame",
            "difference",
            "frame-and-difference",
            "adam",
            "rmsprop",
            "reinforce",
            "a2c",
            "ppo",
            "shared",
            "separate",
            "written",
            "autodiff"
        ])
        .prop_map(|s| format!("{s:?}")),
        any::<bool>().prop_map(|b| b.to_string()),
        Just("[1, 2]".to_string()),
        Just("{ a = 1 }".to_string()),
    ]
}

fn agent_table() -> impl Strategy<Value = String> {
    proptest::collection::vec((proptest::sample::select(fields()), value()), 0..8).prop_map(
        |fields| {
            let mut table = String::from("[[agents]]\n");
            for (field, value) in fields {
                table.push_str(&format!("{field} = {value}\n"));
            }
            table
        },
    )
}

/// One iteration of training with `config` on the lights: it runs, or stops on a number that
/// is not finite (an absurd learning rate may do that), and never panics. The lights cannot be
/// evaluated as Pong, so evaluation during training is left out.
fn runs_a_step(config: &TrainingConfig) {
    let step = TrainingConfig {
        episodes: config.episodes.min(config.trajectories_per_update as u64),
        eval_every: None,
        ..config.clone()
    };
    let dir = tempfile::tempdir().unwrap();
    if let Err(e) = train_in(&step, &|| Ok(Lights::new()), dir.path(), StartMode::New) {
        let e = format!("{e:#}");
        // The NaN guard's stop: "episode N: ... Training stopped; the last good checkpoint
        // ...". The lights have no pixels: a convolutional network is refused them by name
        // (it trains on Pong in tests/suite/ppo.rs).
        let no_pixels = config.network == Network::Conv
            && e.contains("network = conv takes observations of 4 square images");
        assert!(
            e.contains("Training stopped") || no_pixels,
            "an accepted config failed to train: {e}\n{config:?}"
        );
    }
}

fn check_accepted(text: &str) {
    let accepted =
        parse("prop", "prop.toml", text).and_then(|e| e.configs(&[], &Settings::default()));
    if let Ok(agents) = accepted {
        assert!(!agents.is_empty());
        for (name, config) in &agents {
            assert!(!name.is_empty());
            runs_a_step(config);
        }
    }
}

/// A JSON value for each field of the config, of the field's own kind: its default (three
/// times in four), or any number of its type (small ones often), any boolean, any of the names
/// its flag accepts, or unset.
fn any_config() -> impl Strategy<Value = Value> {
    let defaults = serde_json::to_value(TrainingConfig::new()).unwrap();
    let flags = Settings::augment_args(clap::Command::new("train"));
    let strategies: Vec<BoxedStrategy<(String, Value)>> = defaults
        .as_object()
        .unwrap()
        .iter()
        .map(|(field, default)| {
            let field = field.clone();
            let values = match default {
                Value::Bool(_) => any::<bool>().prop_map(Value::from).boxed(),
                Value::String(_) => {
                    let arg = flags.get_arguments().find(|a| a.get_id() == &field);
                    let names: Vec<String> = arg
                        .unwrap_or_else(|| panic!("no flag for {field}"))
                        .get_possible_values()
                        .iter()
                        .map(|v| v.get_name().to_string())
                        .collect();
                    proptest::sample::select(names)
                        .prop_map(Value::from)
                        .boxed()
                }
                Value::Number(n) if n.is_u64() => number().boxed(),
                Value::Number(_) => real().boxed(),
                // Optional: unset, or a number of either kind.
                _ => prop_oneof![Just(Value::Null), number(), real()].boxed(),
            };
            // Most fields keep their default in each case: with the config's many fields, a
            // case that changed all of them would almost never be one training accepts.
            prop_oneof![3 => Just(default.clone()), 1 => values]
                .prop_map(move |v| (field.clone(), v))
                .boxed()
        })
        .collect();
    strategies.prop_map(|fields| Value::Object(fields.into_iter().collect()))
}

/// A count: mostly small ones (which every field accepts), sometimes 0 or any at all.
fn number() -> impl Strategy<Value = Value> {
    prop_oneof![8 => 1u64..5, 1 => Just(0u64), 1 => any::<u64>()].prop_map(Value::from)
}

/// A finite number, mostly within (0, 1) (which every field accepts), sometimes 0 or any at
/// all. JSON, like config.json, has no NaN or infinity: the file tests above give those.
fn real() -> impl Strategy<Value = Value> {
    prop_oneof![8 => 0.001f64..1.0, 1 => Just(0.0), 1 => -1e30f64..1e30]
        .prop_map(|v| Value::Number(serde_json::Number::from_f64(v).expect("finite")))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,200}") {
        check_accepted(&text);
    }

    #[test]
    fn arbitrary_agent_tables_never_panic(tables in proptest::collection::vec(agent_table(), 0..4), description in value()) {
        let text = format!("description = {description}\n{}", tables.join("\n"));
        check_accepted(&text);
    }
}

/// Whatever the checks accept trains; whatever they refuse, each problem names a field that
/// was given a value other than its default. Written out rather than with `proptest!` so that it
/// can count the configs that trained: a generator that made only refused ones would test
/// nothing.
#[test]
fn hyperparameter_checks_accept_only_what_training_can_run() {
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig::with_cases(256));
    let (accepted, refused) = (std::cell::Cell::new(0), std::cell::Cell::new(0));
    runner
        .run(&any_config(), |fields| {
            // A value of the wrong type for its field (a negative or fractional count, a name
            // that is not the field's) is refused by reading, as in config.json.
            let Ok(config) = serde_json::from_value::<TrainingConfig>(fields) else {
                return Ok(());
            };
            let problems = config.problems();
            if problems.is_empty() {
                accepted.set(accepted.get() + 1);
                runs_a_step(&config);
            } else {
                refused.set(refused.get() + 1);
                let given = serde_json::to_value(&config).unwrap();
                let defaults = serde_json::to_value(TrainingConfig::new()).unwrap();
                for problem in &problems {
                    let field = problem.split([' ', ':']).next().unwrap();
                    prop_assert!(
                        given.get(field).is_some() && given[field] != defaults[field],
                        "{problem} names no field that was changed: {given}"
                    );
                }
            }
            Ok(())
        })
        .unwrap();
    assert!(
        accepted.get() >= 10 && refused.get() >= 10,
        "{} configs trained and {} were refused out of 256",
        accepted.get(),
        refused.get()
    );
}
