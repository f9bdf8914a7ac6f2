//! The networks as PyTorch state dicts: `safetensors` files written and read, and PyTorch's own
//! `.pt`/`.pth` files read, through `burn-store`, under the names and shapes of the `nn.Module`
//! a user writes in a few lines:
//!
//! - the paper's network: `fc1.weight` `[hidden, inputs]`, `fc1.bias`, `fc2.weight`
//!   `[actions, hidden]`, `fc2.bias`; an actor-critic's value head beside it is `critic.weight`
//!   `[1, hidden]` and `critic.bias`, after its own `critic_fc1.weight` `[value_hidden, inputs]`
//!   and `critic_fc1.bias` when it has one;
//! - the convolutional network as CleanRL's `ppo_atari.py` names it: `network.0`, `network.2`
//!   and `network.4` (the convolutions), `network.7` (the hidden layer), `actor`, `critic`.
//!
//! A file is checked against the names and shapes the config wants before anything is loaded,
//! so that an unknown or missing tensor, or one of another shape, is refused by its PyTorch name.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use burn::tensor::DType;
use burn_store::{
    BurnToPyTorchAdapter, HalfPrecisionAdapter, KeyRemapper, ModuleAdapter, ModuleSnapshot,
    ModuleStore, PyTorchToBurnAdapter, PytorchStore, SafetensorsStore,
};

use crate::conv::CONVOLUTIONS;
use crate::{ActorCritic, ActorCriticConfig, ConvPolicy, ConvPolicyConfig, Policy, Value};

/// How the numbers of an exported file are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// 32-bit floats: the trained weights to the bit.
    F32,
    /// 16-bit floats: half the size, each weight rounded to the nearest half-precision value.
    F16,
}

/// Errors of reading and writing state dicts.
#[derive(Debug, thiserror::Error)]
pub enum PortableError {
    #[error("{path} could not be read as a {format} state dict: {reason}")]
    Unreadable {
        path: PathBuf,
        format: &'static str,
        reason: String,
    },
    #[error(
        "{path} does not hold the tensors its config describes:\n{problems}\nthe config wants: \
         {wanted}"
    )]
    Mismatch {
        path: PathBuf,
        problems: String,
        wanted: String,
    },
    #[error("{path}: {reason}")]
    Load { path: PathBuf, reason: String },
    #[error("the network could not be written as safetensors: {0}")]
    Write(String),
}

/// The tensors a network of these sizes has, by PyTorch name, with their PyTorch shapes.
pub type TensorShapes = BTreeMap<String, Vec<usize>>;

/// Burn's module paths and the PyTorch names they become, as prefixes.
type Names = &'static [(&'static str, &'static str)];

const POLICY_NAMES: Names = &[("hidden", "fc1"), ("output", "fc2")];
const ACTOR_CRITIC_NAMES: Names = &[
    ("policy.hidden", "fc1"),
    ("policy.output", "fc2"),
    ("value.hidden", "critic_fc1"),
    ("value.output", "critic"),
];
const CONV_NAMES: Names = &[
    ("conv1", "network.0"),
    ("conv2", "network.2"),
    ("conv3", "network.4"),
    ("hidden", "network.7"),
    ("actor", "actor"),
    ("critic", "critic"),
];

/// The paper's network's tensors, and its value head's with `with_value`.
pub fn policy_shapes(config: &ActorCriticConfig, with_value: bool) -> TensorShapes {
    let p = &config.policy;
    let mut shapes = TensorShapes::new();
    linear(&mut shapes, "fc1", p.input_size, p.hidden_size);
    linear(&mut shapes, "fc2", p.hidden_size, p.num_actions);
    if with_value {
        let fan_in = match config.value_hidden_size {
            Some(hidden) => {
                linear(&mut shapes, "critic_fc1", p.input_size, hidden);
                hidden
            }
            None => p.hidden_size,
        };
        linear(&mut shapes, "critic", fan_in, 1);
    }
    shapes
}

/// The convolutional network's tensors.
pub fn conv_shapes(config: &ConvPolicyConfig) -> TensorShapes {
    let mut shapes = TensorShapes::new();
    let mut channels = config.frames;
    for (i, (filters, kernel, _)) in CONVOLUTIONS.into_iter().enumerate() {
        let name = format!("network.{}", 2 * i);
        shapes.insert(
            format!("{name}.weight"),
            vec![filters, channels, kernel, kernel],
        );
        shapes.insert(format!("{name}.bias"), vec![filters]);
        channels = filters;
    }
    linear(
        &mut shapes,
        "network.7",
        config.feature_size(),
        config.hidden_size,
    );
    linear(&mut shapes, "actor", config.hidden_size, config.num_actions);
    linear(&mut shapes, "critic", config.hidden_size, 1);
    shapes
}

fn linear(shapes: &mut TensorShapes, name: &str, inputs: usize, outputs: usize) {
    shapes.insert(format!("{name}.weight"), vec![outputs, inputs]);
    shapes.insert(format!("{name}.bias"), vec![outputs]);
}

/// The paper's network, with its value head if given, as the bytes of a safetensors file.
pub fn policy_to_safetensors<B: Backend>(
    policy: &Policy<B>,
    value: Option<&Value<B>>,
    precision: Precision,
) -> Result<Vec<u8>, PortableError> {
    match value {
        Some(value) => {
            let network = ActorCritic {
                policy: policy.clone(),
                value: value.clone(),
            };
            to_safetensors(&network, ACTOR_CRITIC_NAMES, precision)
        }
        None => to_safetensors(policy, POLICY_NAMES, precision),
    }
}

/// The convolutional network as the bytes of a safetensors file.
pub fn conv_to_safetensors<B: Backend>(
    network: &ConvPolicy<B>,
    precision: Precision,
) -> Result<Vec<u8>, PortableError> {
    to_safetensors(network, CONV_NAMES, precision)
}

fn to_safetensors<B: Backend, M: ModuleSnapshot<B>>(
    module: &M,
    names: Names,
    precision: Precision,
) -> Result<Vec<u8>, PortableError> {
    let adapter: Box<dyn ModuleAdapter> = match precision {
        Precision::F32 => Box::new(BurnToPyTorchAdapter),
        Precision::F16 => Box::new(BurnToPyTorchAdapter.chain(HalfPrecisionAdapter::new())),
    };
    let mut store = SafetensorsStore::from_bytes(None)
        .with_to_adapter(BoxedAdapter(adapter))
        .remap(remapper(names, Direction::ToPyTorch))
        .metadata("producer", "pixel-perfect");
    module
        .save_into(&mut store)
        .map_err(|e| PortableError::Write(e.to_string()))?;
    store
        .get_bytes()
        .map_err(|e| PortableError::Write(e.to_string()))
}

/// The paper's network (and its value head, when `config` has one and `with_value`) read from a
/// safetensors or PyTorch file, refused unless it holds exactly the tensors of
/// [`policy_shapes`].
pub fn policy_from_file<B: Backend>(
    path: &Path,
    config: &ActorCriticConfig,
    with_value: bool,
    device: &B::Device,
) -> Result<(Policy<B>, Option<Value<B>>), PortableError> {
    let mut source = StateDict::new(path);
    let wanted = policy_shapes(config, with_value);
    let half = source.check(&wanted)?;
    // The initialisation is overwritten by the load; a fixed seed keeps it cheap and quiet.
    let mut network = config.init::<B>(0, device);
    if with_value {
        source.load_into(&mut network, ACTOR_CRITIC_NAMES, half)?;
        Ok((network.policy, Some(network.value)))
    } else {
        source.load_into(&mut network.policy, POLICY_NAMES, half)?;
        Ok((network.policy, None))
    }
}

/// The convolutional network read from a safetensors or PyTorch file, refused unless it holds
/// exactly the tensors of [`conv_shapes`].
pub fn conv_from_file<B: Backend>(
    path: &Path,
    config: &ConvPolicyConfig,
    device: &B::Device,
) -> Result<ConvPolicy<B>, PortableError> {
    let mut source = StateDict::new(path);
    let half = source.check(&conv_shapes(config))?;
    let mut network = config.layers::<B>(device);
    source.load_into(&mut network, CONV_NAMES, half)?;
    Ok(network)
}

/// A state dict on disk, in either format.
struct StateDict {
    path: PathBuf,
    pytorch: bool,
}

impl StateDict {
    fn new(path: &Path) -> Self {
        let pytorch = path
            .extension()
            .is_some_and(|e| e == "pt" || e == "pth" || e == "bin");
        Self {
            path: path.to_path_buf(),
            pytorch,
        }
    }

    fn format(&self) -> &'static str {
        if self.pytorch {
            "PyTorch"
        } else {
            "safetensors"
        }
    }

    fn unreadable(&self, reason: impl std::fmt::Display) -> PortableError {
        PortableError::Unreadable {
            path: self.path.clone(),
            format: self.format(),
            reason: reason.to_string(),
        }
    }

    /// The file's tensors by name: their shapes and types.
    fn tensors(&self) -> Result<BTreeMap<String, (Vec<usize>, DType)>, PortableError> {
        if !self.path.is_file() {
            return Err(self.unreadable("no such file"));
        }
        let read = |all: &BTreeMap<String, burn_store::TensorSnapshot>| {
            all.iter()
                .map(|(name, t)| (name.clone(), (t.shape.to_vec(), t.dtype)))
                .collect()
        };
        if self.pytorch {
            let mut store = PytorchStore::from_file(&self.path);
            store
                .get_all_snapshots()
                .map(read)
                .map_err(|e| self.unreadable(e))
        } else {
            let mut store = SafetensorsStore::from_file(&self.path);
            store
                .get_all_snapshots()
                .map(read)
                .map_err(|e| self.unreadable(e))
        }
    }

    /// Refuses a file whose tensors are not exactly `wanted` (each named with both shapes), or
    /// not all of one float type; returns whether they are half precision.
    fn check(&mut self, wanted: &TensorShapes) -> Result<bool, PortableError> {
        let found = self.tensors()?;
        let mut problems = Vec::new();
        for (name, shape) in wanted {
            match found.get(name) {
                None => problems.push(format!("  missing: {name} {shape:?}")),
                Some((have, _)) if have != shape => problems.push(format!(
                    "  wrong shape: {name} is {have:?} in the file, the config wants {shape:?}"
                )),
                Some(_) => {}
            }
        }
        for (name, (shape, _)) in &found {
            if !wanted.contains_key(name) {
                problems.push(format!("  unknown: {name} {shape:?}"));
            }
        }
        let types: std::collections::BTreeSet<String> =
            found.values().map(|(_, t)| format!("{t:?}")).collect();
        let half = match found.values().next().map(|(_, t)| *t) {
            _ if types.len() > 1 => {
                problems.push(format!(
                    "  tensors of several types ({}): all must be F32 or all F16",
                    types.into_iter().collect::<Vec<_>>().join(", ")
                ));
                false
            }
            Some(DType::F16) if self.pytorch => {
                problems.push(
                    "  half-precision tensors in a PyTorch file: save it in float32 \
                     (`torch.save({k: v.float() for k, v in state_dict.items()}, path)`) or as \
                     safetensors"
                        .to_string(),
                );
                true
            }
            Some(DType::F16) => true,
            Some(DType::F32) | None => false,
            Some(other) => {
                problems.push(format!("  tensors of type {other:?}: must be F32 or F16"));
                false
            }
        };
        if problems.is_empty() {
            return Ok(half);
        }
        let wanted = wanted
            .iter()
            .map(|(name, shape)| format!("{name} {shape:?}"))
            .collect::<Vec<_>>()
            .join(", ");
        Err(PortableError::Mismatch {
            path: self.path.clone(),
            problems: problems.join("\n"),
            wanted,
        })
    }

    /// Loads the (checked) file into `module`, renaming PyTorch's names into Burn's paths,
    /// transposing the linear layers and widening half precision to f32.
    fn load_into<B: Backend, M: ModuleSnapshot<B>>(
        &mut self,
        module: &mut M,
        names: Names,
        half: bool,
    ) -> Result<(), PortableError> {
        let adapter: Box<dyn ModuleAdapter> = if half {
            Box::new(PyTorchToBurnAdapter.chain(HalfPrecisionAdapter::new()))
        } else {
            Box::new(PyTorchToBurnAdapter)
        };
        let remapper = remapper(names, Direction::ToBurn);
        let result = if self.pytorch {
            // The PyTorch store applies PyTorchToBurnAdapter itself (its files are f32: see
            // `check`).
            let mut store = PytorchStore::from_file(&self.path)
                .remap(remapper)
                .allow_partial(false);
            module.load_from(&mut store).map_err(|e| e.to_string())
        } else {
            let mut store = SafetensorsStore::from_file(&self.path)
                .remap(remapper)
                .with_from_adapter(BoxedAdapter(adapter))
                .allow_partial(false);
            module.load_from(&mut store).map_err(|e| e.to_string())
        };
        let result = result.map_err(|reason| PortableError::Load {
            path: self.path.clone(),
            reason,
        })?;
        if !result.errors.is_empty() || !result.missing.is_empty() {
            return Err(PortableError::Load {
                path: self.path.clone(),
                reason: result.to_string(),
            });
        }
        Ok(())
    }
}

#[derive(Clone, Copy)]
enum Direction {
    ToPyTorch,
    ToBurn,
}

fn remapper(names: Names, direction: Direction) -> KeyRemapper {
    let mut remapper = KeyRemapper::new();
    for &(burn, torch) in names {
        let (from, to) = match direction {
            Direction::ToPyTorch => (burn, torch),
            Direction::ToBurn => (torch, burn),
        };
        remapper = remapper
            .add_pattern(format!("^{}\\.", regex_escape(from)), format!("{to}."))
            .expect("a valid pattern");
    }
    remapper
}

fn regex_escape(text: &str) -> String {
    text.replace('.', "\\.")
}

/// A boxed adapter passed where the stores take one by value.
#[derive(Clone)]
struct BoxedAdapter(Box<dyn ModuleAdapter>);

impl ModuleAdapter for BoxedAdapter {
    fn adapt(&self, snapshot: &burn_store::TensorSnapshot) -> burn_store::TensorSnapshot {
        self.0.adapt(snapshot)
    }

    fn get_alternative_param_name(&self, name: &str, container: &str) -> Option<String> {
        self.0.get_alternative_param_name(name, container)
    }

    fn clone_box(&self) -> Box<dyn ModuleAdapter> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::NdArray;

    use crate::PolicyConfig;

    type B = NdArray;

    fn written(bytes: &[u8], name: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        (dir, path)
    }

    fn values<const D: usize>(tensor: Tensor<B, D>) -> Vec<f32> {
        tensor.into_data().to_vec().unwrap()
    }

    fn small_actor_critic(value_hidden_size: Option<usize>) -> ActorCriticConfig {
        ActorCriticConfig::new(PolicyConfig::new().with_input_size(30).with_hidden_size(7))
            .with_value_hidden_size(value_hidden_size)
    }

    #[test]
    fn the_papers_network_is_written_under_pytorchs_names_and_shapes_and_read_back_to_the_bit() {
        let device = Default::default();
        let config = small_actor_critic(None);
        let policy = config.policy.init::<B>(3, &device);
        let bytes = policy_to_safetensors(&policy, None, Precision::F32).unwrap();
        let (_dir, path) = written(&bytes, "model.safetensors");

        let tensors = StateDict::new(&path).tensors().unwrap();
        let shapes: TensorShapes = tensors
            .iter()
            .map(|(name, (shape, _))| (name.clone(), shape.clone()))
            .collect();
        assert_eq!(shapes, policy_shapes(&config, false));
        assert_eq!(shapes["fc1.weight"], vec![7, 30]);
        assert_eq!(shapes["fc2.weight"], vec![2, 7]);

        let (loaded, value) = policy_from_file::<B>(&path, &config, false, &device).unwrap();
        assert!(value.is_none());
        assert_eq!(
            values(loaded.hidden.weight.val()),
            values(policy.hidden.weight.val())
        );
        assert_eq!(
            values(loaded.output.bias.unwrap().val()),
            values(policy.output.bias.clone().unwrap().val())
        );
        // PyTorch's fc1.weight is Burn's hidden weight transposed: its row h is hidden unit h.
        let burn = values(policy.hidden.weight.val());
        let file = StateDict::new(&path);
        let mut store = SafetensorsStore::from_file(&file.path);
        let fc1 = store.get_snapshot("fc1.weight").unwrap().unwrap();
        let torch: Vec<f32> = fc1.to_data().unwrap().to_vec().unwrap();
        assert_eq!(torch[2 * 30 + 5], burn[5 * 7 + 2]);
    }

    #[test]
    fn a_value_head_of_its_own_travels_with_the_policy_and_half_precision_halves_the_file() {
        let device = Default::default();
        // Inputs enough that the tensors outweigh the file's header.
        let config = ActorCriticConfig::new(
            PolicyConfig::new()
                .with_input_size(2000)
                .with_hidden_size(7),
        )
        .with_value_hidden_size(Some(5));
        let network = config.init::<B>(4, &device);
        let full =
            policy_to_safetensors(&network.policy, Some(&network.value), Precision::F32).unwrap();
        let half =
            policy_to_safetensors(&network.policy, Some(&network.value), Precision::F16).unwrap();
        assert!(
            half.len() < full.len() * 6 / 10,
            "{} vs {}",
            half.len(),
            full.len()
        );

        let (_dir, path) = written(&half, "model.safetensors");
        let names: Vec<String> = StateDict::new(&path)
            .tensors()
            .unwrap()
            .into_keys()
            .collect();
        assert_eq!(
            names,
            [
                "critic.bias",
                "critic.weight",
                "critic_fc1.bias",
                "critic_fc1.weight",
                "fc1.bias",
                "fc1.weight",
                "fc2.bias",
                "fc2.weight"
            ]
        );
        let (_, value) = policy_from_file::<B>(&path, &config, true, &device).unwrap();
        let value = value.unwrap();
        let original = values(network.value.hidden.as_ref().unwrap().weight.val());
        let loaded = values(value.hidden.unwrap().weight.val());
        for (a, b) in original.iter().zip(&loaded) {
            // Half precision keeps 11 significant bits.
            assert!((a - b).abs() <= a.abs() / 1024.0 + 1e-7, "{a} vs {b}");
        }
        assert_ne!(original, loaded, "half precision rounds");
    }

    #[test]
    fn the_convolutional_network_is_written_as_cleanrl_names_it_and_read_back_to_the_bit() {
        let device = Default::default();
        let config = ConvPolicyConfig::new().with_side(36).with_hidden_size(8);
        let network = config.init::<B>(5, &device);
        let bytes = conv_to_safetensors(&network, Precision::F32).unwrap();
        let (_dir, path) = written(&bytes, "model.safetensors");
        let tensors = StateDict::new(&path).tensors().unwrap();
        assert_eq!(tensors["network.0.weight"].0, vec![32, 4, 8, 8]);
        assert_eq!(tensors["network.7.weight"].0, vec![8, 64]);
        assert_eq!(tensors["actor.weight"].0, vec![2, 8]);
        assert_eq!(tensors.len(), conv_shapes(&config).len());
        let loaded = conv_from_file::<B>(&path, &config, &device).unwrap();
        assert_eq!(
            values(loaded.conv2.weight.val()),
            values(network.conv2.weight.val())
        );
        assert_eq!(
            values(loaded.hidden.weight.val()),
            values(network.hidden.weight.val())
        );
        assert_eq!(
            values(loaded.critic.bias.unwrap().val()),
            values(network.critic.bias.clone().unwrap().val())
        );
    }

    #[test]
    fn a_file_of_other_tensors_is_refused_naming_each_tensor_and_both_shapes() {
        let device = Default::default();
        let config = small_actor_critic(None);
        let other = small_actor_critic(Some(5));
        let network = other.init::<B>(1, &device);
        // A policy of another hidden size, without the value head the loader asks for.
        let wider = PolicyConfig::new().with_input_size(30).with_hidden_size(9);
        let bytes =
            policy_to_safetensors(&wider.init::<B>(1, &device), None, Precision::F32).unwrap();
        let (_dir, path) = written(&bytes, "model.safetensors");
        let error = policy_from_file::<B>(&path, &config, true, &device)
            .unwrap_err()
            .to_string();
        assert!(
            error.contains(
                "wrong shape: fc1.weight is [9, 30] in the file, the config wants [7, 30]"
            ),
            "{error}"
        );
        assert!(error.contains("missing: critic.weight [1, 7]"), "{error}");

        let bytes =
            policy_to_safetensors(&network.policy, Some(&network.value), Precision::F32).unwrap();
        let (_dir, path) = written(&bytes, "model.safetensors");
        let error = policy_from_file::<B>(&path, &config, false, &device)
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("unknown: critic_fc1.weight [5, 30]"),
            "{error}"
        );

        let (_dir, path) = written(b"not a state dict", "model.safetensors");
        let error = policy_from_file::<B>(&path, &config, false, &device).unwrap_err();
        assert!(matches!(error, PortableError::Unreadable { .. }), "{error}");
    }
}
