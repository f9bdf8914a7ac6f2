//! `export` and `import` as a user runs them: a trained run exported and imported again is the
//! same policy to the bit and plays the same games, and `report` reads either; half precision halves the file and stays
//! within its rounding, as a safetensors file or as a run's own record; a state dict that does not fit its config is refused naming the tensor
//! and both shapes.

use std::path::Path;

use burn::backend::NdArray;
use model::Policy;
use pixel_perfect::export::{PortableConfig, PortablePolicy};

use crate::common::{assert_ok, assert_user_error, pixel_perfect};

/// A short A2C run (a policy and its own value head) in `dir/run`.
fn trained(dir: &Path) {
    let out = pixel_perfect(
        dir,
        &[
            "train",
            "--algorithm",
            "a2c",
            "--observation",
            "difference",
            "--value-head",
            "separate",
            "--value-hidden-size",
            "16",
            "--hidden-size",
            "32",
            "--num-envs",
            "2",
            "--rollout-steps",
            "32",
            "--max-frames",
            "1000",
            "--out",
            "run",
        ],
    );
    assert_ok(&out);
}

/// The weights and biases of `layers`, in order, as numbers.
fn layer_values<'a, B: burn::prelude::Backend>(
    layers: impl IntoIterator<Item = &'a burn::nn::Linear<B>>,
) -> Vec<Vec<f32>> {
    layers
        .into_iter()
        .flat_map(|l| {
            [
                l.weight.val(),
                l.bias.clone().unwrap().val().unsqueeze_dim(0),
            ]
        })
        .map(|t| t.into_data().to_vec().unwrap())
        .collect()
}

fn weights(run: &Path) -> Vec<Vec<f32>> {
    let policy = Policy::<NdArray>::load(run, &Default::default()).unwrap();
    layer_values([&policy.hidden, &policy.output])
}

/// Every tensor of an exported folder's `model.safetensors`, as read back.
fn state_dict(folder: &Path) -> Vec<Vec<f32>> {
    let config = PortableConfig::read(&folder.join("config.json")).unwrap();
    let policy = PortablePolicy::load_state_dict(&folder.join("model.safetensors"), &config);
    let PortablePolicy::Mlp { policy, value } = policy.unwrap() else {
        panic!("the paper's network")
    };
    let value = value.expect("a value head");
    let mut layers = vec![&policy.hidden, &policy.output, &value.output];
    layers.extend(value.hidden.as_ref());
    layer_values(layers)
}

fn eval_json(dir: &Path, model: &str) -> serde_json::Value {
    let out = pixel_perfect(
        dir,
        &[
            "eval", "--model", model, "--games", "2", "--seed", "4", "--json",
        ],
    );
    assert_ok(&out);
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn an_exported_run_imports_to_the_same_weights_and_plays_the_same_games() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    trained(d);
    assert_ok(&pixel_perfect(
        d,
        &["export", "--model", "run", "--out", "agent", "--games", "2"],
    ));
    for file in [
        "model.safetensors",
        "config.json",
        "README.md",
        "replay.gif",
    ] {
        assert!(d.join("agent").join(file).is_file(), "{file}");
    }
    let card = std::fs::read_to_string(d.join("agent/README.md")).unwrap();
    assert!(
        card.starts_with("---\nlibrary_name: pixel-perfect\n"),
        "{card}"
    );
    assert!(card.contains("model-index:") && card.contains("type: mean_reward"));
    let config = std::fs::read_to_string(d.join("agent/config.json")).unwrap();
    assert!(config.contains("\"critic_fc1.weight\""), "{config}");

    assert_ok(&pixel_perfect(
        d,
        &[
            "import",
            "--from",
            "agent/model.safetensors",
            "--out",
            "imported",
        ],
    ));
    assert!(
        weights(&d.join("imported")) == weights(&d.join("run")),
        "weights changed"
    );
    // The value head came along: the imported run exports to the same file.
    assert_ok(&pixel_perfect(
        d,
        &[
            "export", "--model", "imported", "--out", "again", "--games", "1",
        ],
    ));
    assert!(
        state_dict(&d.join("again")) == state_dict(&d.join("agent")),
        "the value head or the policy changed on the way"
    );

    // report reads a model without training logs: its weights and games.
    for model in ["imported", "agent"] {
        assert_ok(&pixel_perfect(d, &["report", model, "--games", "1"]));
        let report = std::fs::read_to_string(d.join(model).join("report/report.md")).unwrap();
        assert!(report.contains("a model without training logs"), "{report}");
        assert!(report.contains("## Win rate"), "{report}");
    }

    let original = eval_json(d, "run");
    assert_eq!(eval_json(d, "imported"), original);
    assert_eq!(eval_json(d, "agent"), original);
    assert_eq!(eval_json(d, "agent/model.safetensors"), original);
}

#[test]
fn half_precision_halves_the_file_and_its_games_are_scored_like_any_models() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    trained(d);
    for (out, half) in [("full", false), ("half", true)] {
        let mut args = vec!["export", "--model", "run", "--out", out, "--games", "2"];
        if half {
            args.push("--half");
        }
        assert_ok(&pixel_perfect(d, &args));
    }
    let size = |f: &str| {
        std::fs::metadata(d.join(f).join("model.safetensors"))
            .unwrap()
            .len()
    };
    assert!(
        size("half") * 10 < size("full") * 6,
        "{} vs {}",
        size("half"),
        size("full")
    );
    assert!(std::fs::read_to_string(d.join("half/config.json"))
        .unwrap()
        .contains("\"precision\": \"f16\""));
    assert_ok(&pixel_perfect(
        d,
        &[
            "import",
            "--from",
            "half/model.safetensors",
            "--out",
            "imported",
        ],
    ));
    for (a, b) in weights(&d.join("imported"))
        .iter()
        .flatten()
        .zip(weights(&d.join("run")).iter().flatten())
    {
        assert!((a - b).abs() <= b.abs() / 1024.0 + 1e-7, "{a} vs {b}");
    }
    let scored = eval_json(d, "half");
    assert_eq!(scored["games"], 2);
}

#[test]
fn a_half_precision_record_is_half_the_size_and_is_read_as_any_runs_model() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    trained(d);
    // As results/ keeps a finished run: its logs, and its model written again in 16 bits.
    std::fs::create_dir_all(d.join("kept")).unwrap();
    for file in ["config.json", "metrics.csv"] {
        std::fs::copy(d.join("run").join(file), d.join("kept").join(file)).unwrap();
    }
    for (out, half) in [("full", false), ("kept", true)] {
        let mut args = vec!["export", "--model", "run", "--out", out, "--record"];
        if half {
            args.push("--half");
        }
        assert_ok(&pixel_perfect(d, &args));
    }
    let size = |f: &str| std::fs::metadata(d.join(f)).unwrap().len();
    for record in ["model.mpk", "value.mpk"] {
        let (half, full) = (
            size(&format!("kept/{record}")),
            size(&format!("full/{record}")),
        );
        assert!(half * 10 < full * 6, "{record}: {half} vs {full}");
    }
    assert_eq!(weights(&d.join("full")), weights(&d.join("run")));
    let (kept, run) = (weights(&d.join("kept")), weights(&d.join("run")));
    assert_ne!(kept, run, "rounded to 16 bits");
    for (a, b) in kept.iter().flatten().zip(run.iter().flatten()) {
        assert!((a - b).abs() <= b.abs() / 1024.0 + 1e-7, "{a} vs {b}");
    }
    assert_eq!(eval_json(d, "kept")["games"], 2);
    assert_ok(&pixel_perfect(d, &["report", "kept", "--games", "1"]));
    assert!(d.join("kept/eval.json").is_file() && d.join("kept/report/report.md").is_file());
    // A record has no card and plays no games: asking for them is refused.
    let out = pixel_perfect(
        d,
        &[
            "export", "--model", "run", "--out", "x", "--record", "--games", "3",
        ],
    );
    assert_user_error(&out, &["--games"]);
    assert!(!d.join("x").exists());
}

#[test]
fn a_state_dict_that_does_not_fit_its_config_is_refused_naming_the_tensor_and_both_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    trained(d);
    assert_ok(&pixel_perfect(
        d,
        &["export", "--model", "run", "--out", "agent", "--games", "1"],
    ));
    // The same weights described as a network of 40 hidden units.
    let config = std::fs::read_to_string(d.join("agent/config.json")).unwrap();
    let wider = config
        .replace("\"hidden_size\": 32", "\"hidden_size\": 40")
        .replace(
            "[\n      32,\n      12800\n    ]",
            "[\n      40,\n      12800\n    ]",
        )
        .replace(
            "\"fc1.bias\": [\n      32\n    ]",
            "\"fc1.bias\": [\n      40\n    ]",
        )
        .replace(
            "[\n      2,\n      32\n    ]",
            "[\n      2,\n      40\n    ]",
        );
    assert_ne!(wider, config);
    std::fs::write(d.join("wider.json"), &wider).unwrap();
    let out = pixel_perfect(
        d,
        &[
            "import",
            "--from",
            "agent/model.safetensors",
            "--config",
            "wider.json",
            "--out",
            "imported",
        ],
    );
    assert_user_error(
        &out,
        &["wrong shape: fc1.weight is [32, 12800] in the file, the config wants [40, 12800]"],
    );
    assert!(!d.join("imported/model.mpk").exists());

    // A config whose tensors disagree with its own sizes names what it should list.
    std::fs::write(
        d.join("inconsistent.json"),
        config.replace("\"hidden_size\": 32", "\"hidden_size\": 40"),
    )
    .unwrap();
    let out = pixel_perfect(
        d,
        &[
            "import",
            "--from",
            "agent/model.safetensors",
            "--config",
            "inconsistent.json",
            "--out",
            "imported",
        ],
    );
    assert_user_error(
        &out,
        &[
            "\"tensors\" are not those its sizes give",
            "fc1.weight [40, 12800]",
        ],
    );

    // A run's own config is not an exported one; a file of weights alone has none.
    let out = pixel_perfect(
        d,
        &[
            "import",
            "--from",
            "agent/model.safetensors",
            "--config",
            "run/config.json",
            "--out",
            "x",
        ],
    );
    assert_user_error(&out, &["is not an exported policy's config"]);
    std::fs::create_dir_all(d.join("bare")).unwrap();
    std::fs::copy(
        d.join("agent/model.safetensors"),
        d.join("bare/w.safetensors"),
    )
    .unwrap();
    let out = pixel_perfect(
        d,
        &["eval", "--model", "bare/w.safetensors", "--games", "1"],
    );
    assert_user_error(&out, &["has no config.json beside it"]);
    let out = pixel_perfect(
        d,
        &[
            "import",
            "--from",
            "nothing.pt",
            "--config",
            "agent/config.json",
            "--out",
            "y",
        ],
    );
    assert_user_error(&out, &["nothing.pt", "no such file"]);
    // An existing run is never overwritten.
    let out = pixel_perfect(
        d,
        &[
            "import",
            "--from",
            "agent/model.safetensors",
            "--out",
            "run",
        ],
    );
    assert_user_error(&out, &["already holds a run"]);
    assert_eq!(weights(&d.join("run")).len(), 4);
}
