//! The convolutional policy of the DQN and PPO Atari papers (Mnih et al. 2015; Schulman et al.
//! 2017, as CleanRL's `ppo_atari.py` builds it): four stacked 84 x 84 grayscale images, three
//! convolutions (32 filters 8 x 8 stride 4, 64 filters 4 x 4 stride 2, 64 filters 3 x 3 stride
//! 1), 512 hidden ReLU units, then an action head and a value head.
//!
//! Unlike the paper's network it has no written-out gradient: it trains through Burn's
//! autodiff, on any backend.

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, relu};

use crate::record::PolicyError;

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
const CONVOLUTIONS: [(usize, usize, usize); 3] = [(32, 8, 4), (64, 4, 2), (64, 3, 1)];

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
    /// from the backend's generator: seed it (`B::seed`) for a reproducible network.
    pub fn init<B: Backend>(&self, device: &B::Device) -> ConvPolicy<B> {
        let gain = std::f64::consts::SQRT_2;
        let mut channels = self.frames;
        let [conv1, conv2, conv3] = CONVOLUTIONS.map(|(filters, kernel, stride)| {
            let mut conv = Conv2dConfig::new([channels, filters], [kernel, kernel])
                .with_stride([stride, stride])
                .init(device);
            conv.weight = orthogonal(conv.weight.dims(), gain, device);
            conv.bias = Some(zeros([filters], device));
            channels = filters;
            conv
        });
        ConvPolicy {
            conv1,
            conv2,
            conv3,
            hidden: linear(self.feature_size(), self.hidden_size, gain, device),
            actor: linear(self.hidden_size, self.num_actions, 0.01, device),
            critic: linear(self.hidden_size, 1, 1.0, device),
        }
    }
}

fn orthogonal<B: Backend, const D: usize>(
    dims: [usize; D],
    gain: f64,
    device: &B::Device,
) -> Param<Tensor<B, D>> {
    Initializer::Orthogonal { gain }.init(dims, device)
}

fn zeros<B: Backend>(dims: [usize; 1], device: &B::Device) -> Param<Tensor<B, 1>> {
    Initializer::Zeros.init(dims, device)
}

fn linear<B: Backend>(inputs: usize, outputs: usize, gain: f64, device: &B::Device) -> Linear<B> {
    let mut layer = LinearConfig::new(inputs, outputs).init(device);
    layer.weight = orthogonal([inputs, outputs], gain, device);
    layer.bias = Some(zeros([outputs], device));
    layer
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
        // A narrow hidden layer: Burn's orthogonal draw of the whole [3136, 512] takes a minute.
        let policy = config.clone().with_hidden_size(16).init::<B>(&device);
        assert_eq!(policy.conv1.weight.dims(), [32, 4, 8, 8]);
        assert_eq!(policy.conv2.weight.dims(), [64, 32, 4, 4]);
        assert_eq!(policy.conv3.weight.dims(), [64, 64, 3, 3]);
        assert_eq!(policy.hidden.weight.dims(), [3136, 16]);
        assert_eq!(policy.actor.weight.dims(), [16, 2]);
        assert_eq!(policy.critic.weight.dims(), [16, 1]);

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
            .init::<B>(&device);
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
    fn autodiff_reaches_every_layer() {
        type A = Autodiff<NdArray>;
        let device = Default::default();
        A::seed(&device, 3);
        // The smallest images the convolutions take, and a narrow hidden layer: quick.
        let config = ConvPolicyConfig::new().with_side(36).with_hidden_size(16);
        let policy = config.init::<A>(&device);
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
