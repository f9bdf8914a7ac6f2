//! Exported agents in Python: the `model.safetensors` that `export` writes, read with the
//! `safetensors` and `numpy` packages under its documented names and shapes, gives this
//! program's action probabilities on real Pong frames preprocessed in Python
//! (`scripts/pixel_perfect_policy.py`); a state dict written by PyTorch's own `torch.save`
//! imports, plays as PyTorch computes it, and exports again to the bit. Ignored (with the
//! reason) where the Python packages are missing, failed there with
//! `PIXEL_PERFECT_REQUIRE_PYTORCH` (which `.ci/run` sets, having installed them).

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::backend::NdArray;
use libtest_mimic::{Completion, Trial};
use model::{ActorCriticConfig, PolicyConfig};
use pixel_perfect::config::{Algorithm, TrainingConfig};
use pixel_perfect::eval::{evaluate, SavedPolicy};
use pixel_perfect::export::{export, import, ExportOptions, PortableConfig};
use pixel_perfect::play::{ActionChoice, GamePolicy};
use pong_env::{ActionSet, Environment, GameRules, ObservationKind, Pong, PongConfig};

/// Frames of real Pong the probabilities are compared on.
const STEPS: usize = 40;

/// A test: its name, the Python modules it needs, and its body.
type PythonTest = (&'static str, &'static [&'static str], fn());

pub fn trials() -> Vec<Trial> {
    let tests: [PythonTest; 4] = [
        (
            "an_exported_policy_gives_this_programs_probabilities_in_numpy",
            &["numpy", "safetensors"],
            an_exported_policy_gives_this_programs_probabilities_in_numpy,
        ),
        (
            "a_state_dict_saved_by_torch_imports_plays_as_torch_computes_and_exports_to_the_bit",
            &["numpy", "safetensors", "torch"],
            a_state_dict_saved_by_torch_imports_plays_as_torch_computes_and_exports_to_the_bit,
        ),
        (
            "an_exported_convolutional_network_loads_into_cleanrls_agent_and_gives_its_probabilities",
            &["numpy", "safetensors", "torch"],
            an_exported_convolutional_network_loads_into_cleanrls_agent_and_gives_its_probabilities,
        ),
        (
            "play_in_gymnasium_plays_an_exported_agent_in_ale_py",
            &["numpy", "safetensors", "torch", "gymnasium", "ale_py"],
            play_in_gymnasium_plays_an_exported_agent_in_ale_py,
        ),
    ];
    tests
        .into_iter()
        .map(|(name, modules, test)| {
            Trial::ignorable_test(format!("pytorch::{name}"), move || {
                match modules_missing(modules) {
                    None => {
                        test();
                        Ok(Completion::Completed)
                    }
                    Some(why) => crate::missing("PIXEL_PERFECT_REQUIRE_PYTORCH", why),
                }
            })
        })
        .collect()
}

fn python() -> String {
    std::env::var("PIXEL_PERFECT_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Why Python cannot import `modules` here, if it cannot.
fn modules_missing(modules: &[&str]) -> Option<String> {
    let python = python();
    let code = format!("import {}", modules.join(", "));
    let hint = format!(
        "install them with `{python} -m pip install {}` (or set PIXEL_PERFECT_PYTHON to a \
         Python that has them; .ci/run installs them)",
        modules.join(" ")
    );
    match Command::new(&python).args(["-c", &code]).output() {
        Ok(out) if out.status.success() => None,
        Ok(out) => Some(format!(
            "{python} cannot import {}: {}; {hint}",
            modules.join(", "),
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        )),
        Err(e) => Some(format!("could not run {python} ({e}); {hint}")),
    }
}

fn scripts_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts")
}

/// Runs `code` in Python with `scripts/` importable, panicking with its output on failure.
fn run_python(code: &str, args: &[&Path]) -> String {
    let out = Command::new(python())
        .arg("-c")
        .arg(code)
        .args(args)
        .env("PYTHONPATH", scripts_dir())
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "python failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// An actor-critic run of the frame-and-difference observation with NOOP among its actions,
/// saved as a run saves it (model.mpk, value.mpk, config.json), in `dir`.
fn saved_run(dir: &Path) -> TrainingConfig {
    saved_run_of(dir, ObservationKind::FrameAndDifference)
}

/// [`saved_run`], seeing `observation`.
fn saved_run_of(dir: &Path, observation: ObservationKind) -> TrainingConfig {
    let config = TrainingConfig::new()
        .with_algorithm(Algorithm::Ppo)
        .with_observation(observation)
        .with_action_set(ActionSet::PaperNoop)
        .with_hidden_size(24)
        .with_seed(7);
    let sizes = ActorCriticConfig::new(
        PolicyConfig::new()
            .with_input_size(observation.size())
            .with_hidden_size(24)
            .with_num_actions(3),
    );
    let network = sizes.init::<NdArray>(7, &Default::default());
    network.policy.save(&dir.join("model")).unwrap();
    network.value.save(&dir.join("value.mpk")).unwrap();
    std::fs::write(dir.join("config.json"), config.to_string()).unwrap();
    config
}

fn export_options(games: u64) -> ExportOptions {
    ExportOptions {
        precision: model::portable::Precision::F32,
        rules: GameRules::default(),
        protocols: Vec::new(),
        games,
        seed: 3,
        threads: 2,
    }
}

/// Plays `STEPS` steps of real Pong with `policy` (its most likely action), keeping each raw
/// frame (the bytes of `frames.bin`, 210 x 160 x 3 each), the action played after it (a byte
/// each in `actions.bin`) and the policy's probabilities there.
fn frames_and_probabilities(policy: &SavedPolicy, dir: &Path) -> Vec<Vec<f32>> {
    let mut env = Pong::new(PongConfig {
        observation: pixel_perfect::eval::observation_for(policy.input_size()).unwrap(),
        action_set: ActionSet::PaperNoop,
        keep_frame: true,
        seed: 11,
        ..PongConfig::default()
    })
    .unwrap();
    let (mut observation, _) = env.reset(Some(11)).unwrap();
    let mut frames = Vec::new();
    let mut actions = Vec::new();
    let mut all = Vec::new();
    let mut hidden = vec![0.0; policy.kept_hidden()];
    for step in 0..STEPS {
        frames.extend_from_slice(observation.frame().unwrap());
        let mut probabilities = vec![0.0; policy.num_actions()];
        policy.forward(&observation, &mut hidden, &mut probabilities);
        all.push(probabilities);
        // Moves that make the difference channels change: up, hold, down.
        let action = step / 5 % 3;
        actions.push(action as u8);
        observation = env.step(action).unwrap().observation;
    }
    std::fs::write(dir.join("frames.bin"), frames).unwrap();
    std::fs::write(dir.join("actions.bin"), actions).unwrap();
    all
}

fn numbers(text: &str) -> Vec<Vec<f32>> {
    serde_json::from_str(text.trim().lines().last().unwrap()).unwrap()
}

fn assert_close(rust: &[Vec<f32>], python: &[Vec<f32>], what: &str) {
    assert_eq!(rust.len(), python.len());
    let worst = rust
        .iter()
        .flatten()
        .zip(python.iter().flatten())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-5, "{what}: differs by up to {worst}");
    // The comparison means something only if the policy is not the same everywhere.
    assert!(
        rust.iter().any(|p| p != &rust[0]),
        "{what}: constant policy"
    );
}

const NUMPY_FORWARD: &str = r#"
import json, sys
import numpy as np
from safetensors.numpy import load_file
from pixel_perfect_policy import Observer, load_config, numpy_probabilities
folder, frames_path, actions_path = sys.argv[1], sys.argv[2], sys.argv[3]
config = load_config(folder)
tensors = load_file(folder + "/model.safetensors")
shapes = {name: list(t.shape) for name, t in tensors.items()}
assert shapes == config["tensors"], (shapes, config["tensors"])
inputs = {"frame-and-difference": 3 * 6400, "frame-difference-and-action": 3 * 6400 + 18}
inputs, hidden, actions = inputs[config["observation"]], config["hidden_size"], len(config["ale_actions"])
documented = {"fc1.weight": [hidden, inputs], "fc1.bias": [hidden],
              "fc2.weight": [actions, hidden], "fc2.bias": [actions],
              "critic.weight": [1, hidden], "critic.bias": [1]}
assert shapes == documented, shapes
assert all(t.dtype == np.float32 for t in tensors.values())
frames = np.fromfile(frames_path, dtype=np.uint8).reshape(-1, 210, 160, 3)
played = np.fromfile(actions_path, dtype=np.uint8)
observer = Observer(config)
out = []
for i, frame in enumerate(frames):
    x = observer.reset(frame) if i == 0 else observer.step(frame, int(played[i - 1]))
    out.append([float(p) for p in numpy_probabilities(tensors, x.astype(np.float64))])
print(json.dumps(out))
"#;

fn an_exported_policy_gives_this_programs_probabilities_in_numpy() {
    // The frame and its difference, and those with the previous action (which Python's
    // observer must take from the actions played).
    let kinds = [
        ObservationKind::FrameAndDifference,
        ObservationKind::FrameDifferenceAndAction,
    ];
    for observation in kinds {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        std::fs::create_dir_all(&run).unwrap();
        saved_run_of(&run, observation);
        let folder = dir.path().join("exported");
        export(&run, &folder, &export_options(2)).unwrap();
        let config = PortableConfig::read(&folder.join("config.json")).unwrap();
        assert_eq!(config.value_head, pixel_perfect::export::ValueHead::Shared);

        let policy = SavedPolicy::load(&folder).unwrap();
        let rust = frames_and_probabilities(&policy, dir.path());
        let python = numbers(&run_python(
            NUMPY_FORWARD,
            &[
                &folder,
                &dir.path().join("frames.bin"),
                &dir.path().join("actions.bin"),
            ],
        ));
        let what = format!("{observation:?}: NumPy's forward pass on Python's preprocessing");
        assert_close(&rust, &python, &what);
    }
}

const TORCH_SAVE: &str = r#"
import json, sys
import numpy as np, torch
from pixel_perfect_policy import Observer, load_config, PongPolicy
folder, frames_path, pt = sys.argv[1], sys.argv[2], sys.argv[3]
config = load_config(folder)
torch.manual_seed(5)
policy = PongPolicy(config)
torch.save(policy.state_dict(), pt)
frames = np.fromfile(frames_path, dtype=np.uint8).reshape(-1, 210, 160, 3)
observer = Observer(config)
out = []
for i, frame in enumerate(frames):
    x = observer.reset(frame) if i == 0 else observer.step(frame)
    out.append([float(p) for p in policy.probabilities(x)])
print(json.dumps(out))
"#;

const SAME_TENSORS: &str = r#"
import sys, torch
from safetensors.torch import load_file
saved = torch.load(sys.argv[1])
exported = load_file(sys.argv[2])
assert saved.keys() == exported.keys(), (saved.keys(), exported.keys())
for name in saved:
    assert torch.equal(saved[name], exported[name]), name
print("same")
"#;

fn a_state_dict_saved_by_torch_imports_plays_as_torch_computes_and_exports_to_the_bit() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    saved_run(&run);
    // The config.json of an export describes the network PyTorch builds.
    let template = dir.path().join("template");
    export(&run, &template, &export_options(1)).unwrap();
    // Frames of real Pong, played by the exported policy.
    let played = SavedPolicy::load(&template).unwrap();
    frames_and_probabilities(&played, dir.path());

    let pt = dir.path().join("policy.pt");
    let torch = numbers(&run_python(
        TORCH_SAVE,
        &[&template, &dir.path().join("frames.bin"), &pt],
    ));
    let imported = dir.path().join("imported");
    import(&pt, &template.join("config.json"), &imported).unwrap();
    let policy = SavedPolicy::load(&imported).unwrap();
    let frames = dir.path().join("replayed");
    std::fs::create_dir_all(&frames).unwrap();
    let rust = frames_and_probabilities(&policy, &frames);
    assert_close(&rust, &torch, "the imported policy against PyTorch's");

    // It plays whole games as any run's model does.
    let games = evaluate(&policy, GameRules::default(), 2, 0, ActionChoice::Sample, 2).unwrap();
    assert_eq!(games.games, 2);

    let again = dir.path().join("again");
    export(&imported, &again, &export_options(1)).unwrap();
    let said = run_python(SAME_TENSORS, &[&pt, &again.join("model.safetensors")]);
    assert_eq!(said.trim(), "same");
}

fn play_in_gymnasium_plays_an_exported_agent_in_ale_py() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    saved_run(&run);
    let folder = dir.path().join("exported");
    export(&run, &folder, &export_options(1)).unwrap();
    let out = Command::new(python())
        .arg(scripts_dir().join("play_in_gymnasium.py"))
        .arg("--model")
        .arg(&folder)
        .args(["--games", "2", "--seed", "1"])
        .output()
        .expect("python runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("games       2"), "{text}");
    // An untrained agent loses whole games: 21 points to the computer in each.
    let stderr = String::from_utf8_lossy(&out.stderr);
    let games: Vec<&str> = stderr.lines().filter(|l| l.starts_with("game ")).collect();
    assert_eq!(games.len(), 2, "{stderr}");
    assert!(games.iter().all(|g| g.ends_with("-21")), "{stderr}");
    assert!(text.contains("mean score  -"), "{text}");
}

/// CleanRL's `ppo_atari.py` network, its state dict loaded strictly from the export.
const CLEANRL_AGENT: &str = r#"
import json, sys
import numpy as np, torch
from torch import nn
from safetensors.torch import load_file
folder, stacks_path = sys.argv[1], sys.argv[2]
config = json.load(open(folder + "/config.json"))
hidden, actions = config["hidden_size"], len(config["ale_actions"])
class Agent(nn.Module):
    def __init__(self):
        super().__init__()
        self.network = nn.Sequential(
            nn.Conv2d(4, 32, 8, stride=4), nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(),
            nn.Flatten(), nn.Linear(64 * 7 * 7, hidden), nn.ReLU())
        self.actor = nn.Linear(hidden, actions)
        self.critic = nn.Linear(hidden, 1)
agent = Agent()
agent.load_state_dict(load_file(folder + "/model.safetensors"), strict=True)
stacks = np.fromfile(stacks_path, dtype=np.uint8).reshape(-1, 4, 84, 84)
with torch.no_grad():
    x = torch.tensor(stacks, dtype=torch.float32) / 255.0
    p = torch.softmax(agent.actor(agent.network(x)), dim=-1)
print(json.dumps(p.tolist()))
"#;

fn an_exported_convolutional_network_loads_into_cleanrls_agent_and_gives_its_probabilities() {
    use burn::module::Param;
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    let config = TrainingConfig::new()
        .with_algorithm(Algorithm::Ppo)
        .with_network(pixel_perfect::config::Network::Conv)
        .with_observation(ObservationKind::Atari)
        .with_hidden_size(32);
    let mut network = model::ConvPolicyConfig::new()
        .with_hidden_size(32)
        .init::<NdArray>(3, &Default::default());
    // CleanRL's initialisation gives the actor a gain of 0.01, which leaves every probability
    // near 1/2: a larger actor makes the comparison mean something.
    network.actor.weight = Param::from_tensor(network.actor.weight.val() * 300.0);
    network.save(&run.join("model")).unwrap();
    std::fs::write(run.join("config.json"), config.to_string()).unwrap();
    let folder = dir.path().join("exported");
    export(&run, &folder, &export_options(1)).unwrap();

    let policy = SavedPolicy::load(&folder).unwrap();
    let mut env = Pong::new(PongConfig {
        observation: ObservationKind::Atari,
        seed: 5,
        ..PongConfig::default()
    })
    .unwrap();
    let (mut observation, _) = env.reset(Some(5)).unwrap();
    let (mut stacks, mut rust) = (Vec::new(), Vec::new());
    let mut hidden = vec![0.0; policy.kept_hidden()];
    for step in 0..24 {
        stacks.extend_from_slice(observation.pixels());
        let mut probabilities = vec![0.0; policy.num_actions()];
        policy.forward(&observation, &mut hidden, &mut probabilities);
        rust.push(probabilities);
        observation = env.step(step / 4 % 2).unwrap().observation;
    }
    std::fs::write(dir.path().join("stacks.bin"), stacks).unwrap();
    let torch = numbers(&run_python(
        CLEANRL_AGENT,
        &[&folder, &dir.path().join("stacks.bin")],
    ));
    assert_close(&rust, &torch, "CleanRL's agent on the exported weights");
}
