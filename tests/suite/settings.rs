//! Every hyperparameter, taken from the config's own list of fields: it can be set from an
//! experiment file and from `train`'s flags, and it survives `config.json`; every experiment
//! file is built into the program.

use clap::{CommandFactory, Parser};
use pixel_perfect::config::{resolve, Settings, TrainingConfig};
use pixel_perfect::experiment::{load, parse};
use serde_json::Value;
use std::path::Path;

/// `train`'s hyperparameter flags alone.
#[derive(Parser)]
struct Flags {
    #[command(flatten)]
    settings: Settings,
}

/// A valid value of `field` other than its default, in JSON.
fn changed_value(field: &str, default: &Value) -> Value {
    match default {
        Value::Bool(b) => Value::Bool(!b),
        Value::Number(n) if n.is_u64() => Value::from(n.as_u64().unwrap() + 1),
        // Halving keeps probabilities, rates and discounts within their ranges.
        Value::Number(n) => Value::from(n.as_f64().unwrap() / 2.0),
        // An optional setting left unset by default.
        Value::Null => Value::from(3),
        Value::String(s) => {
            let command = Flags::command();
            let arg = command
                .get_arguments()
                .find(|a| a.get_id() == field)
                .unwrap_or_else(|| panic!("no flag for {field}"));
            let other = arg
                .get_possible_values()
                .into_iter()
                .map(|v| v.get_name().to_string())
                .find(|v| v != s)
                .unwrap_or_else(|| panic!("{field} has one value only"));
            Value::String(other)
        }
        other => panic!("{field}: no way to change {other}"),
    }
}

/// The other settings a field's changed value needs to be valid: the convolutional network
/// sees pixels and trains with PPO through autodiff.
fn companions(field: &str) -> Vec<(&'static str, Value)> {
    match field {
        "network" => vec![
            ("observation", Value::from("atari")),
            ("algorithm", Value::from("ppo")),
            ("gradient", Value::from("autodiff")),
        ],
        _ => Vec::new(),
    }
}

/// The default config with `field` set to `value`, and its companions.
fn expected(field: &str, value: &Value) -> TrainingConfig {
    let mut config = serde_json::to_value(TrainingConfig::new()).unwrap();
    config[field] = value.clone();
    for (other, value) in companions(field) {
        config[other] = value;
    }
    serde_json::from_value(config).unwrap()
}

/// `value` as the text a flag takes.
fn flag_text(value: &Value) -> String {
    match value {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

#[test]
fn every_field_is_set_by_an_experiment_file_and_by_a_flag_and_survives_config_json() {
    let defaults = serde_json::to_value(TrainingConfig::new()).unwrap();
    let in_config: Vec<&String> = defaults.as_object().unwrap().keys().collect();
    assert_eq!(
        in_config.len(),
        Settings::FIELDS.len(),
        "the settings and the config have the same fields"
    );
    let dir = tempfile::tempdir().unwrap();
    for &field in Settings::FIELDS {
        let value = changed_value(field, &defaults[field]);
        let wanted = expected(field, &value);
        assert_ne!(wanted, TrainingConfig::new(), "{field} did not change");

        // value.to_string() is JSON, which is also TOML for numbers, booleans and strings.
        let mut text = format!("[[agents]]\nname = \"a\"\n{field} = {value}\n");
        let mut args = vec![
            "train".to_string(),
            format!("--{}", field.replace('_', "-")),
            flag_text(&value),
        ];
        for (other, value) in companions(field) {
            text.push_str(&format!("{other} = {value}\n"));
            args.push(format!("--{}", other.replace('_', "-")));
            args.push(flag_text(&value));
        }
        let from_file = parse("t", "t.toml", &text)
            .and_then(|e| e.configs(&[], &Settings::default()))
            .unwrap_or_else(|e| panic!("{field} from a file: {e:#}"));
        assert_eq!(from_file[0].1, wanted, "{field} from a file");

        let flags =
            Flags::try_parse_from(&args).unwrap_or_else(|e| panic!("{field} from a flag: {e}"));
        let from_flag = resolve(&[&flags.settings]).unwrap();
        assert_eq!(from_flag, wanted, "{field} from {args:?}");

        let path = dir.path().join("config.json");
        std::fs::write(&path, wanted.to_string()).unwrap();
        assert_eq!(
            TrainingConfig::read(&path).unwrap(),
            wanted,
            "{field} through config.json"
        );
    }
}

#[test]
fn flags_keep_their_shorthands() {
    let config = |args: &[&str]| {
        let flags =
            Flags::try_parse_from(std::iter::once("train").chain(args.iter().copied())).unwrap();
        resolve(&[&flags.settings]).unwrap()
    };
    // A bare boolean flag turns its setting on.
    assert!(config(&["--normalize-advantages"]).normalize_advantages);
    assert!(
        config(&["--restart-return-at-point", "--normalize-advantages"]).restart_return_at_point
    );
    // --max-steps 0 plays whole games, on top of a layer that caps them.
    let capped = Settings {
        max_steps: Flags::try_parse_from(["train", "--max-steps", "1000"])
            .unwrap()
            .settings
            .max_steps,
        ..Settings::default()
    };
    let whole = Flags::try_parse_from(["train", "--max-steps", "0"]).unwrap();
    assert_eq!(resolve(&[&capped]).unwrap().max_steps, Some(1000));
    assert_eq!(
        resolve(&[&capped, &whole.settings]).unwrap().max_steps,
        None
    );
    // A later layer wins, and an unset field keeps the earlier one's value.
    let first = Flags::try_parse_from(["train", "--gamma", "0.5", "--seed", "7"]).unwrap();
    let second = Flags::try_parse_from(["train", "--gamma", "0.9"]).unwrap();
    let both = resolve(&[&first.settings, &second.settings]).unwrap();
    assert_eq!((both.gamma, both.seed), (0.9, 7));
    // Values training cannot run with are refused, each named.
    let bad = Flags::try_parse_from(["train", "--gamma", "2", "--episodes", "0"]).unwrap();
    let problems = resolve(&[&bad.settings]).unwrap_err().0;
    assert_eq!(problems.len(), 2, "{problems:?}");
}

#[test]
fn every_experiment_file_is_shipped_in_the_program_as_written() {
    // Outside the repository a user has only the built-in copies, so each file in
    // experiments/ must be one of them, with the same agents and settings.
    let files = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments");
    let nowhere = tempfile::tempdir().unwrap();
    let configs = |experiment: &pixel_perfect::experiment::Experiment| -> Vec<(String, Value)> {
        let configs = experiment.configs(&[], &Settings::default()).unwrap();
        configs
            .into_iter()
            .map(|(name, config)| (name, serde_json::to_value(config).unwrap()))
            .collect()
    };
    let mut names = 0;
    for entry in std::fs::read_dir(&files).unwrap().flatten() {
        let path = entry.path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let name = path.file_stem().unwrap().to_str().unwrap();
        let from_file = load(name, &files).unwrap();
        let built_in = load(name, nowhere.path())
            .unwrap_or_else(|e| panic!("{name} is not built into the program: {e:#}"));
        assert!(built_in.source.starts_with("built-in"), "{name}");
        assert_eq!(configs(&from_file), configs(&built_in), "{name}");
        names += 1;
    }
    assert!(
        names >= 10,
        "only {names} experiment files found in {}",
        files.display()
    );
}
