//! The convolutional policy of the DQN and PPO Atari papers (Mnih et al. 2015; Schulman et al.
//! 2017, as CleanRL's `ppo_atari.py` builds it): four stacked 84 x 84 grayscale images, three
//! convolutions (32 filters 8 x 8 stride 4, 64 filters 4 x 4 stride 2, 64 filters 3 x 3 stride
//! 1), 512 hidden ReLU units, then an action head and a value head.
//!
//! Unlike the paper's network it has no written-out gradient: it trains through Burn's
//! autodiff, on any backend.

use std::path::{Path, PathBuf};

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, relu};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::portable::Precision;
use crate::record::{read_config, read_record, save_with_config, PolicyError};

/// Sizes of the convolutional policy; the defaults are the Atari papers'.
#[derive(Config, Debug, PartialEq, Eq)]
pub struct ConvPolicyConfig {
    /// Images stacked in an observation.
    #[config(default = 4)]
    pub frames: usize,
    /// Side of each square image.
    #[config(default = 84)]
    pub side: usize,
    /// Hidden ReLU units after the convolutions.
    #[config(default = 512)]
    pub hidden_size: usize,
    /// Actions: up and down.
    #[config(default = 2)]
    pub num_actions: usize,
}

/// The three convolutions: (filters, kernel, stride).
pub(crate) const CONVOLUTIONS: [(usize, usize, usize); 3] = [(32, 8, 4), (64, 4, 2), (64, 3, 1)];

impl ConvPolicyConfig {
    /// The side of the last convolution's output.
    pub fn feature_side(&self) -> usize {
        CONVOLUTIONS
            .iter()
            .fold(self.side, |side, &(_, kernel, stride)| {
                side.saturating_sub(kernel) / stride + 1
            })
    }

    /// Inputs of the hidden layer: the last convolution's outputs, flattened.
    pub fn feature_size(&self) -> usize {
        CONVOLUTIONS[2].0 * self.feature_side().pow(2)
    }

    /// Refuses sizes the network cannot have: images smaller than the convolutions need.
    pub fn validate(&self) -> Result<(), PolicyError> {
        let smallest = 36; // 8 + 4 x (4 + 2 x (3 - 1) - 1): one output of the last convolution
        if self.frames == 0
            || self.side < smallest
            || self.hidden_size == 0
            || !(2..=crate::MAX_ACTIONS).contains(&self.num_actions)
        {
            return Err(PolicyError::InvalidConfig(format!(
                "frames and hidden_size must be positive, side at least {smallest} and \
                 num_actions within 2..={} (got {} frames of side {}, {} hidden, {} actions)",
                crate::MAX_ACTIONS,
                self.frames,
                self.side,
                self.hidden_size,
                self.num_actions
            )));
        }
        Ok(())
    }

    /// The network initialised as CleanRL's `ppo_atari.py` does: orthogonal weights with gain
    /// sqrt(2), the action head's 0.01 and the value head's 1, zero biases. The draws come
    /// from `seed` alone, so every backend starts from the same network.
    pub fn init<B: Backend>(&self, seed: u64, device: &B::Device) -> ConvPolicy<B> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gain = std::f64::consts::SQRT_2;
        let mut network = self.layers(device);
        for conv in [&mut network.conv1, &mut network.conv2, &mut network.conv3] {
            // PyTorch's rule for a convolution: each filter flattened is a row.
            let dims @ [filters, channels, kernel, _] = conv.weight.dims();
            let weights = orthogonal(filters, channels * kernel * kernel, gain, &mut rng);
            conv.weight = param(weights, dims, device);
            conv.bias = Some(param(vec![0.0; filters], [filters], device));
        }
        for (layer, gain) in [
            (&mut network.hidden, gain),
            (&mut network.actor, 0.01),
            (&mut network.critic, 1.0),
        ] {
            let [inputs, outputs] = layer.weight.dims();
            // PyTorch's [outputs, inputs] weight, transposed into Burn's [inputs, outputs].
            let torch = orthogonal(outputs, inputs, gain, &mut rng);
            let burn: Vec<f32> = (0..inputs * outputs)
                .map(|k| torch[(k % outputs) * inputs + k / outputs])
                .collect();
            layer.weight = param(burn, [inputs, outputs], device);
            layer.bias = Some(param(vec![0.0; outputs], [outputs], device));
        }
        network
    }

    /// The layers of these sizes with Burn's default initialisation (quick): what a record
    /// is loaded into.
    pub(crate) fn layers<B: Backend>(&self, device: &B::Device) -> ConvPolicy<B> {
        let mut channels = self.frames;
        let [conv1, conv2, conv3] = CONVOLUTIONS.map(|(filters, kernel, stride)| {
            let conv = Conv2dConfig::new([channels, filters], [kernel, kernel])
                .with_stride([stride, stride])
                .init(device);
            channels = filters;
            conv
        });
        ConvPolicy {
            conv1,
            conv2,
            conv3,
            hidden: LinearConfig::new(self.feature_size(), self.hidden_size).init(device),
            actor: LinearConfig::new(self.hidden_size, self.num_actions).init(device),
            critic: LinearConfig::new(self.hidden_size, 1).init(device),
        }
    }
}

/// A `rows x columns` matrix, row-major, whose rows (or columns, whichever are fewer) are
/// orthonormal, times `gain`: a Gaussian matrix orthonormalised by modified Gram-Schmidt in
/// f64, which is its QR decomposition's Q with R's diagonal positive (PyTorch's
/// `orthogonal_`). Burn's own orthogonal initializer takes a minute for the hidden layer.
fn orthogonal(rows: usize, columns: usize, gain: f64, rng: &mut impl Rng) -> Vec<f32> {
    let (long, short) = (rows.max(columns), rows.min(columns));
    // `short` vectors of length `long`, each made orthogonal to those before it.
    let mut q: Vec<Vec<f64>> = (0..short)
        .map(|_| (0..long).map(|_| standard_normal(rng)).collect())
        .collect();
    for i in 0..short {
        let (done, rest) = q.split_at_mut(i);
        let v = &mut rest[0];
        for u in done.iter() {
            let dot: f64 = u.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(u).for_each(|(x, a)| *x -= dot * a);
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
    }
    let mut matrix = vec![0.0f32; rows * columns];
    for (i, v) in q.iter().enumerate() {
        for (j, &x) in v.iter().enumerate() {
            // The vectors are the columns of a tall matrix, or the rows of a wide one.
            let at = if rows >= columns {
                j * columns + i
            } else {
                i * columns + j
            };
            matrix[at] = (gain * x) as f32;
        }
    }
    matrix
}

/// A draw of N(0, 1), by Box and Muller's transform.
fn standard_normal(rng: &mut impl Rng) -> f64 {
    let u: f64 = 1.0 - rng.random::<f64>(); // in (0, 1]: its log is finite
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

fn param<B: Backend, const D: usize>(
    values: Vec<f32>,
    dims: [usize; D],
    device: &B::Device,
) -> Param<Tensor<B, D>> {
    Param::from_tensor(Tensor::from_data(TensorData::new(values, dims), device))
}

/// The convolutional policy and its value head.
#[derive(Module, Debug)]
pub struct ConvPolicy<B: Backend> {
    /// 32 filters 8 x 8, stride 4, over the stacked images: its weight is `[32, frames, 8, 8]`.
    pub conv1: Conv2d<B>,
    pub conv2: Conv2d<B>,
    pub conv3: Conv2d<B>,
    /// The flattened features to the hidden units.
    pub hidden: Linear<B>,
    /// Hidden units to action logits.
    pub actor: Linear<B>,
    /// Hidden units to the state's value.
    pub critic: Linear<B>,
}

impl<B: Backend> ConvPolicy<B> {
    /// The hidden units of a batch of observations, `[batch, frames, side, side]` pixels in
    /// 0..=255 (scaled to 0..=1 here, as the papers do).
    pub fn features(&self, pixels: Tensor<B, 4>) -> Tensor<B, 2> {
        let x = pixels / 255.0;
        let x = relu(self.conv1.forward(x));
        let x = relu(self.conv2.forward(x));
        let x = relu(self.conv3.forward(x));
        let [batch, channels, height, width] = x.dims();
        relu(
            self.hidden
                .forward(x.reshape([batch, channels * height * width])),
        )
    }

    /// Action logits and state values of a batch: `[batch, actions]` and `[batch, 1]`, what
    /// [`crate::ppo_loss`] takes.
    pub fn logits_and_values(&self, pixels: Tensor<B, 4>) -> (Tensor<B, 2>, Tensor<B, 2>) {
        let features = self.features(pixels);
        (
            self.actor.forward(features.clone()),
            self.critic.forward(features),
        )
    }

    /// The action logits alone (REINFORCE and play, which have no use for the value).
    pub fn logits(&self, pixels: Tensor<B, 4>) -> Tensor<B, 2> {
        self.actor.forward(self.features(pixels))
    }

    /// The sizes this network was made with.
    pub fn config(&self) -> ConvPolicyConfig {
        let [_, frames, side_kernel, _] = self.conv1.weight.dims();
        let [features, hidden_size] = self.hidden.weight.dims();
        let [_, num_actions] = self.actor.weight.dims();
        // The side whose features the hidden layer takes (the inverse of `feature_side`).
        let feature_side = ((features / CONVOLUTIONS[2].0) as f64).sqrt().round() as usize;
        let side = CONVOLUTIONS
            .iter()
            .rev()
            .fold(feature_side, |side, &(_, k, s)| (side - 1) * s + k);
        debug_assert_eq!(side_kernel, CONVOLUTIONS[0].1);
        ConvPolicyConfig {
            frames,
            side,
            hidden_size,
            num_actions,
        }
    }

    /// Saves the network as `<stem>.mpk` with its config as `<stem>.json` (see
    /// [`record_stem`]), each written under a temporary name and renamed; returns the record's
    /// path.
    pub fn save(&self, path: &Path) -> Result<PathBuf, PolicyError> {
        self.save_as(path, Precision::F32)
    }

    /// [`ConvPolicy::save`] with the weights stored at `precision`.
    pub fn save_as(&self, path: &Path, precision: Precision) -> Result<PathBuf, PolicyError> {
        save_with_config(self, &self.config(), path, precision)
    }

    /// Loads a network saved by [`ConvPolicy::save`], checking its sizes against its config.
    pub fn load(path: &Path, device: &B::Device) -> Result<Self, PolicyError> {
        let (record_path, config) = read_config::<ConvPolicyConfig>(path)?;
        config.validate()?;
        Self::load_with_config(&record_path, &config, device)
    }

    /// Loads the record at `record_path` into a network of `config`'s sizes.
    pub fn load_with_config(
        record_path: &Path,
        config: &ConvPolicyConfig,
        device: &B::Device,
    ) -> Result<Self, PolicyError> {
        let record = read_record::<ConvPolicyRecord<B>, B>(record_path, device)?;
        let network = config.layers::<B>(device).load_record(record);
        let found = network.config();
        if &found != config {
            return Err(PolicyError::SizeMismatch {
                path: record_path.to_path_buf(),
                expected: format!("{config:?}"),
                found: format!("{found:?}"),
            });
        }
        Ok(network)
    }

    /// Action log-probabilities and state values of a batch: `[batch, actions]` and `[batch]`.
    pub fn log_probabilities_and_values(
        &self,
        pixels: Tensor<B, 4>,
    ) -> (Tensor<B, 2>, Tensor<B, 1>) {
        let features = self.features(pixels);
        let log_probabilities = log_softmax(self.actor.forward(features.clone()), 1);
        let values = self.critic.forward(features).squeeze_dim::<1>(1);
        (log_probabilities, values)
    }

    /// Observations as the `[batch, frames, side, side]` tensor the network takes: each a
    /// stack of `frames` images of `side x side` bytes, oldest first, each row-major.
    pub fn pixels(
        stacks: &[&[u8]],
        frames: usize,
        side: usize,
        device: &B::Device,
    ) -> Tensor<B, 4> {
        let values: Vec<f32> = stacks
            .iter()
            .flat_map(|stack| {
                assert_eq!(stack.len(), frames * side * side, "a stack of another size");
                stack.iter().map(|&p| f32::from(p))
            })
            .collect();
        Tensor::from_data(
            TensorData::new(values, [stacks.len(), frames, side, side]),
            device,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};

    type B = NdArray;

    #[test]
    fn the_atari_network_has_the_papers_sizes() {
        let config = ConvPolicyConfig::new();
        // 84 -> (84 - 8) / 4 + 1 = 20 -> (20 - 4) / 2 + 1 = 9 -> 9 - 3 + 1 = 7.
        assert_eq!(config.feature_side(), 7);
        assert_eq!(config.feature_size(), 3136);
        config.validate().unwrap();
        assert!(config.clone().with_side(35).validate().is_err());
        config.clone().with_side(36).validate().unwrap();
        assert_eq!(config.clone().with_side(36).feature_side(), 1);
        assert!(config.clone().with_num_actions(1).validate().is_err());

        let device = Default::default();
        let policy = config.init::<B>(0, &device);
        assert_eq!(policy.conv1.weight.dims(), [32, 4, 8, 8]);
        assert_eq!(policy.conv2.weight.dims(), [64, 32, 4, 4]);
        assert_eq!(policy.conv3.weight.dims(), [64, 64, 3, 3]);
        assert_eq!(policy.hidden.weight.dims(), [3136, 512]);
        assert_eq!(policy.actor.weight.dims(), [512, 2]);
        assert_eq!(policy.critic.weight.dims(), [512, 1]);
        assert_eq!(policy.config(), config);
        assert_eq!(
            config
                .clone()
                .with_side(36)
                .init::<B>(0, &device)
                .config()
                .side,
            36
        );

        let stacks = [
            vec![0u8; 4 * 84 * 84],
            vec![255u8; 4 * 84 * 84],
            vec![87u8; 4 * 84 * 84],
        ];
        let refs: Vec<&[u8]> = stacks.iter().map(Vec::as_slice).collect();
        let (log_probabilities, values) =
            policy.log_probabilities_and_values(ConvPolicy::pixels(&refs, 4, 84, &device));
        assert_eq!(log_probabilities.dims(), [3, 2]);
        assert_eq!(values.dims(), [3]);
        // Each row is a distribution; a black screen meets zero biases: logits 0, value 0.
        let probabilities: Vec<f32> = log_probabilities.exp().into_data().to_vec().unwrap();
        for row in probabilities.chunks(2) {
            assert!((row[0] + row[1] - 1.0).abs() < 1e-5, "{row:?}");
        }
        assert!((probabilities[0] - 0.5).abs() < 1e-6);
        let values: Vec<f32> = values.into_data().to_vec().unwrap();
        assert_eq!(values[0], 0.0);
    }

    #[test]
    fn weights_are_orthogonal_with_their_gains() {
        let device = Default::default();
        // A narrow hidden layer keeps the test quick; the shapes test inits the whole network.
        let policy = ConvPolicyConfig::new()
            .with_hidden_size(16)
            .init::<B>(0, &device);
        // The actor's [16, 2] weight has orthonormal columns times 0.01.
        let w = policy.actor.weight.val();
        let gram: Vec<f32> = w
            .clone()
            .transpose()
            .matmul(w)
            .into_data()
            .to_vec()
            .unwrap();
        let expected = [1e-4, 0.0, 0.0, 1e-4];
        for (g, e) in gram.iter().zip(expected) {
            assert!((g - e).abs() < 1e-7, "{gram:?}");
        }
        // conv1's 32 filters, each flattened to 256 values, are orthogonal with norm sqrt(2).
        let f = policy.conv1.weight.val().reshape([32, 256]);
        let gram: Vec<f32> = f
            .clone()
            .matmul(f.transpose())
            .into_data()
            .to_vec()
            .unwrap();
        for i in 0..32 {
            for j in 0..32 {
                let e = if i == j { 2.0 } else { 0.0 };
                assert!(
                    (gram[i * 32 + j] - e).abs() < 1e-4,
                    "({i}, {j}): {}",
                    gram[i * 32 + j]
                );
            }
        }
    }

    #[test]
    fn gram_schmidt_gives_orthonormal_rows_or_columns_from_the_seed_alone() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (rows, columns) in [(3, 7), (7, 3), (4, 4)] {
            let m = orthogonal(rows, columns, 2.0, &mut rng);
            let (n, dot): (usize, Box<dyn Fn(usize, usize) -> f64>) = if rows < columns {
                let m = m.clone();
                let row = move |a: usize, b: usize| {
                    (0..columns)
                        .map(|j| (m[a * columns + j] * m[b * columns + j]) as f64)
                        .sum()
                };
                (rows, Box::new(row))
            } else {
                let m = m.clone();
                let column = move |a: usize, b: usize| {
                    (0..rows)
                        .map(|i| (m[i * columns + a] * m[i * columns + b]) as f64)
                        .sum()
                };
                (columns, Box::new(column))
            };
            for a in 0..n {
                for b in 0..n {
                    let expected = if a == b { 4.0 } else { 0.0 };
                    assert!((dot(a, b) - expected).abs() < 1e-5, "{rows}x{columns}");
                }
            }
        }
        let draw = |seed| orthogonal(5, 9, 1.0, &mut ChaCha8Rng::seed_from_u64(seed));
        assert_eq!(draw(1), draw(1));
        assert_ne!(draw(1), draw(2));
    }

    #[test]
    fn a_saved_network_loads_back_and_a_wrong_file_is_named() {
        let device = Default::default();
        let dir = tempfile::tempdir().unwrap();
        let config = ConvPolicyConfig::new().with_side(36).with_hidden_size(8);
        let network = config.init::<B>(4, &device);
        let path = network.save(&dir.path().join("model")).unwrap();
        assert_eq!(path, dir.path().join("model.mpk"));
        let loaded = ConvPolicy::<B>::load(dir.path(), &device).unwrap();
        assert_eq!(loaded.config(), config);
        let weights =
            |n: &ConvPolicy<B>| -> Vec<f32> { n.conv1.weight.val().into_data().to_vec().unwrap() };
        assert_eq!(weights(&loaded), weights(&network));
        // A config of other sizes than the record's is refused by name.
        config
            .clone()
            .with_hidden_size(9)
            .save(dir.path().join("model.json"))
            .unwrap();
        let error = ConvPolicy::<B>::load(dir.path(), &device).unwrap_err();
        assert!(matches!(error, PolicyError::SizeMismatch { .. }), "{error}");
        assert!(matches!(
            ConvPolicy::<B>::load(&dir.path().join("none"), &device),
            Err(PolicyError::Missing { .. })
        ));
    }

    #[test]
    fn autodiff_reaches_every_layer() {
        type A = Autodiff<NdArray>;
        let device = Default::default();
        // The smallest images the convolutions take, and a narrow hidden layer: quick.
        let config = ConvPolicyConfig::new().with_side(36).with_hidden_size(16);
        let policy = config.init::<A>(3, &device);
        let stack: Vec<u8> = (0..4 * 36 * 36).map(|i| (i * 7 % 256) as u8).collect();
        let (log_probabilities, values) =
            policy.log_probabilities_and_values(ConvPolicy::pixels(&[&stack], 4, 36, &device));
        let loss =
            log_probabilities.slice([0..1, 0..1]).sum().neg() + values.powf_scalar(2.0).sum();
        let gradients = loss.backward();
        let norm = |name: &str, squares: Option<f32>| {
            let norm = squares.unwrap_or_else(|| panic!("{name} has no gradient"));
            assert!(norm > 0.0 && norm.is_finite(), "{name}: {norm}");
        };
        let squares4 =
            |g: Option<Tensor<NdArray, 4>>| g.map(|g| g.powf_scalar(2.0).sum().into_scalar());
        let squares2 =
            |g: Option<Tensor<NdArray, 2>>| g.map(|g| g.powf_scalar(2.0).sum().into_scalar());
        norm("conv1", squares4(policy.conv1.weight.grad(&gradients)));
        norm("conv3", squares4(policy.conv3.weight.grad(&gradients)));
        norm("hidden", squares2(policy.hidden.weight.grad(&gradients)));
        norm("actor", squares2(policy.actor.weight.grad(&gradients)));
    }
}
