use burn::backend::{Autodiff, NdArray};
use burn::tensor::activation::log_softmax;

use super::*;
use crate::{PpoLoss, PpoSample, PpoTerms};

type B = NdArray;
type AB = Autodiff<NdArray>;

const INPUTS: usize = 30;

fn config(value_hidden_size: Option<usize>) -> ActorCriticConfig {
    ActorCriticConfig::new(
        PolicyConfig::new()
            .with_input_size(INPUTS)
            .with_hidden_size(12)
            .with_num_actions(3),
    )
    .with_value_hidden_size(value_hidden_size)
}

fn observations() -> Vec<Vec<u32>> {
    vec![
        vec![0, 3, 17, 29],
        vec![5, 6, 7],
        vec![],
        vec![1, 2, 3, 20, 21],
    ]
}

fn dense<Bk: Backend>(obs: &[Vec<u32>], device: &Bk::Device) -> Tensor<Bk, 2> {
    let mut data = vec![0f32; obs.len() * INPUTS];
    for (row, active) in obs.iter().enumerate() {
        for &i in active {
            data[row * INPUTS + i as usize] = 1.0;
        }
    }
    Tensor::from_data(TensorData::new(data, [obs.len(), INPUTS]), device)
}

fn to_vec<Bk: Backend, const D: usize>(t: Tensor<Bk, D>) -> Vec<f32> {
    t.into_data().convert::<f32>().to_vec().unwrap()
}

fn assert_close(a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol, "at {i}: {x} vs {y}");
    }
}

/// A sample's data, owned (the minibatch tests build them too).
#[derive(Debug, Clone)]
pub(super) struct Step {
    pub(super) active: Vec<u32>,
    pub(super) action: usize,
    pub(super) old_log_probability: f32,
    pub(super) old_value: f32,
    pub(super) advantage: f32,
    pub(super) target: f32,
}

impl Step {
    pub(super) fn sample(&self) -> PpoSample<'_> {
        PpoSample {
            active: &self.active,
            action: self.action,
            old_log_probability: self.old_log_probability,
            old_value: self.old_value,
            advantage: self.advantage,
            target: self.target,
        }
    }
}

/// Four steps whose rollout ("old") log-probabilities and values are the current ones moved by
/// chosen offsets, so that with epsilon 0.2 and value clip 0.5 some terms are clipped and
/// some not: ratios e^0.5 (A > 0: clipped, no gradient), e^-0.3 (A > 0: below the range, the
/// unclipped term is the larger and keeps its gradient), 1 (inside), e^-1 (A < 0: clipped,
/// no gradient); V moved by -0.8 (outside the clip, the unclipped error the larger), 0.1
/// (inside), 0, and 2 (outside, the clipped error the larger: no gradient).
fn steps(weights: &ActorCriticWeights) -> Vec<Step> {
    let actions = [0, 2, 1, 1];
    let log_ratios = [0.5, -0.3, 0.0, -1.0];
    let advantages = [1.5, 2.0, -0.7, -1.2];
    let value_moves = [-0.8, 0.1, 0.0, 2.0];
    let target_offsets = [1.0, 0.5, -0.4, 1.0];
    let mut activations = Activations::default();
    observations()
        .into_iter()
        .enumerate()
        .map(|(t, active)| {
            let value = weights.forward(&active, &mut activations);
            let log_p = activations.log_probabilities[actions[t]];
            Step {
                action: actions[t],
                old_log_probability: log_p - log_ratios[t],
                old_value: value - value_moves[t],
                advantage: advantages[t],
                target: value + target_offsets[t],
                active,
            }
        })
        .collect()
}

/// The mean PPO loss of `steps` through Burn's dense forward, as CleanRL writes it.
fn burn_loss(model: &ActorCritic<AB>, steps: &[Step], loss: &PpoLoss) -> Tensor<AB, 1> {
    let device = Default::default();
    let n = steps.len();
    let obs: Vec<Vec<u32>> = steps.iter().map(|s| s.active.clone()).collect();
    let (logits, values) = model.forward(dense::<AB>(&obs, &device));
    let column = |f: fn(&Step) -> f32| {
        let v: Vec<f32> = steps.iter().map(f).collect();
        Tensor::<AB, 2>::from_data(TensorData::new(v, [n, 1]), &device)
    };
    let actions: Vec<i64> = steps.iter().map(|s| s.action as i64).collect();
    let actions = Tensor::<AB, 2, Int>::from_data(TensorData::new(actions, [n, 1]), &device);
    let log_probs = log_softmax(logits, 1);
    let new_log_p = log_probs.clone().gather(1, actions);
    let ratio = (new_log_p - column(|s| s.old_log_probability)).exp();
    let advantage = column(|s| s.advantage);
    let policy = match loss.clip {
        Some(eps) => (ratio.clone() * advantage.clone().neg())
            .max_pair(ratio.clamp(1.0 - eps, 1.0 + eps) * advantage.neg()),
        None => ratio * advantage.neg(),
    };
    let entropy = (log_probs.clone().exp() * log_probs).sum_dim(1).neg();
    let target = column(|s| s.target);
    let error = values.clone() - target.clone();
    let value = match loss.value_clip {
        Some(c) => {
            let old = column(|s| s.old_value);
            let clipped = old.clone() + (values - old).clamp(-c, c) - target;
            (error.clone() * error).max_pair(clipped.clone() * clipped)
        }
        None => error.clone() * error,
    } * 0.5;
    (policy - entropy * loss.entropy_coefficient + value * loss.value_coefficient).mean()
}

/// Every parameter's gradient from Burn's autodiff, in [`ActorCriticGradient::values`]' order.
fn autodiff_gradient(model: &ActorCritic<AB>, loss: Tensor<AB, 1>) -> Vec<f32> {
    let grads = loss.backward();
    let linear = |l: &Linear<AB>, out: &mut Vec<f32>| {
        out.extend(to_vec(l.weight.grad(&grads).unwrap()));
        out.extend(to_vec(l.bias.as_ref().unwrap().grad(&grads).unwrap()));
    };
    let mut all = Vec::new();
    linear(&model.policy.hidden, &mut all);
    linear(&model.policy.output, &mut all);
    if let Some(l) = &model.value.hidden {
        linear(l, &mut all);
    }
    linear(&model.value.output, &mut all);
    all
}

/// The written-out gradient and loss terms (means) of `steps`.
fn written_out(
    weights: &ActorCriticWeights,
    steps: &[Step],
    loss: &PpoLoss,
) -> (Vec<f32>, PpoTerms) {
    let mut gradient = ActorCriticGradient::zeros_like(weights);
    let mut terms = PpoTerms::default();
    let weight = 1.0 / steps.len() as f32;
    for step in steps {
        terms += weights.accumulate_ppo_gradient(&mut gradient, &step.sample(), loss, weight);
    }
    (gradient.values().collect(), terms)
}

const PPO: PpoLoss = PpoLoss {
    clip: Some(0.2),
    value_clip: Some(0.5),
    value_coefficient: 0.5,
    entropy_coefficient: 0.05,
};

const A2C: PpoLoss = PpoLoss {
    clip: None,
    value_clip: None,
    value_coefficient: 0.5,
    entropy_coefficient: 0.05,
};

#[test]
fn the_weights_give_the_dense_burn_probabilities_and_values() {
    let device = Default::default();
    for value_hidden in [None, Some(7)] {
        let model = config(value_hidden).init::<B>(1, &device);
        let weights = model.weights();
        let obs = observations();
        let (logits, values) = model.forward(dense::<B>(&obs, &device));
        let log_probs = to_vec(log_softmax(logits, 1));
        let values = to_vec(values);
        let mut activations = Activations::default();
        for (t, active) in obs.iter().enumerate() {
            let v = weights.forward(active, &mut activations);
            assert!((v - values[t]).abs() < 1e-5, "{v} vs {}", values[t]);
            assert_close(
                &activations.log_probabilities,
                &log_probs[t * 3..t * 3 + 3],
                1e-5,
            );
            let exp: Vec<f32> = log_probs[t * 3..t * 3 + 3]
                .iter()
                .map(|l| l.exp())
                .collect();
            assert_close(&activations.probabilities, &exp, 1e-5);
        }
        // The policy part is the policy the same seed gives alone, so that a run's model.mpk
        // holds the same network whichever algorithm made it.
        let alone = config(value_hidden).policy.init::<B>(1, &device).weights();
        assert_eq!(weights.policy, alone);
        assert!(weights.is_finite());
    }
}

#[test]
fn the_written_out_ppo_gradient_equals_autodiff_through_the_dense_network() {
    let device = Default::default();
    for value_hidden in [None, Some(7)] {
        for loss in [PPO, A2C] {
            let model = config(value_hidden).init::<AB>(2, &device);
            let weights = model.weights();
            let steps = steps(&weights);
            let (ours, terms) = written_out(&weights, &steps, &loss);
            let reference = burn_loss(&model, &steps, &loss);
            let reference_loss = reference.clone().into_scalar();
            assert!(
                (terms.loss - reference_loss).abs() < 1e-5,
                "{value_hidden:?} {loss:?}: loss {} vs {reference_loss}",
                terms.loss
            );
            let expected = autodiff_gradient(&model, reference);
            assert_eq!(ours.len(), expected.len());
            assert!(ours.iter().any(|g| g.abs() > 1e-2));
            assert_close(&ours, &expected, 2e-5);

            // And as Burn parameters, keyed by the model's ids.
            let mut gradient = ActorCriticGradient::zeros_like(&weights);
            for step in &steps {
                weights.accumulate_ppo_gradient(&mut gradient, &step.sample(), &loss, 0.25);
            }
            let params = gradient.to_params(&model);
            let w: Tensor<B, 2> = params.get(model.value.output.weight.id).unwrap();
            assert_eq!(w.dims(), [value_hidden.unwrap_or(12), 1]);
            let w: Tensor<B, 2> = params.get(model.policy.hidden.weight.id).unwrap();
            assert_close(&to_vec(w), &expected[..INPUTS * 12], 2e-5);
        }
    }
}

#[test]
fn each_term_alone_matches_autodiff_too() {
    // With the other coefficients at zero, so that no term's error hides behind another's.
    let device = Default::default();
    let only = |value: f32, entropy: f32, advantage_scale: f32| {
        let model = config(Some(5)).init::<AB>(3, &device);
        let weights = model.weights();
        let mut steps = steps(&weights);
        for s in &mut steps {
            s.advantage *= advantage_scale;
        }
        let loss = PpoLoss {
            value_coefficient: value,
            entropy_coefficient: entropy,
            ..PPO
        };
        let (ours, _) = written_out(&weights, &steps, &loss);
        let expected = autodiff_gradient(&model, burn_loss(&model, &steps, &loss));
        assert!(ours.iter().any(|g| g.abs() > 1e-3));
        assert_close(&ours, &expected, 2e-5);
    };
    only(0.0, 0.0, 1.0); // the clipped surrogate
    only(1.0, 0.0, 0.0); // the clipped value loss
    only(0.0, 1.0, 0.0); // the entropy
}

#[test]
fn a_clipped_sample_contributes_no_policy_gradient() {
    let device = Default::default();
    let weights = config(None).init::<B>(4, &device).weights();
    let loss = PpoLoss {
        value_coefficient: 0.0,
        entropy_coefficient: 0.0,
        ..PPO
    };
    let steps = steps(&weights);
    // Step 0: ratio e^0.5 > 1.2 with A > 0; step 3: ratio e^-1 < 0.8 with A < 0.
    for t in [0, 3] {
        let (gradient, terms) = written_out(&weights, &steps[t..t + 1], &loss);
        assert!(gradient.iter().all(|&g| g == 0.0), "step {t}");
        assert_eq!(terms.clipped, 1.0);
        // Its loss is the clipped term's: -A (1 +- epsilon).
        let bound = if steps[t].advantage > 0.0 { 1.2 } else { 0.8 };
        assert!((terms.policy_loss + steps[t].advantage * bound).abs() < 1e-6);
    }
    // Step 1's ratio is outside the range too (counted as clipped), but below it with A > 0:
    // the unclipped term is the larger, and it has its gradient.
    let (gradient, terms) = written_out(&weights, &steps[1..2], &loss);
    assert_eq!(terms.clipped, 1.0);
    assert!(gradient.iter().any(|&g| g != 0.0));
}

#[test]
fn the_entropy_gradient_is_the_hand_computed_one() {
    // Two actions, p = softmax(z): H = -(p0 ln p0 + p1 ln p1) and dH/dz0 = p0 p1 ln(p1 / p0),
    // dH/dz1 = -dH/dz0. The loss is -c H, whose gradient at the output bias is -c dH/dz.
    let device = Default::default();
    let config = ActorCriticConfig::new(
        PolicyConfig::new()
            .with_input_size(INPUTS)
            .with_hidden_size(6),
    );
    let weights = config.init::<B>(5, &device).weights();
    let active = [2u32, 9, 11];
    let mut activations = Activations::default();
    weights.forward(&active, &mut activations);
    let (p0, p1) = (activations.probabilities[0], activations.probabilities[1]);
    let c = 0.3;
    let loss = PpoLoss {
        clip: Some(0.2),
        value_clip: None,
        value_coefficient: 0.0,
        entropy_coefficient: c,
    };
    let step = Step {
        active: active.to_vec(),
        action: 1,
        old_log_probability: activations.log_probabilities[1],
        old_value: 0.0,
        advantage: 0.0,
        target: 0.0,
    };
    let mut gradient = ActorCriticGradient::zeros_like(&weights);
    let terms = weights.accumulate_ppo_gradient(&mut gradient, &step.sample(), &loss, 1.0);
    let entropy = -(p0 * p0.ln() + p1 * p1.ln());
    assert!((terms.entropy - entropy).abs() < 1e-6);
    assert!((terms.loss + c * entropy).abs() < 1e-6);
    let d_h_d_z0 = p0 * p1 * (p1 / p0).ln();
    assert!(
        d_h_d_z0.abs() > 1e-3,
        "pick a seed with unequal probabilities"
    );
    let output_bias = &gradient.policy.output_bias;
    assert_close(output_bias, &[-c * d_h_d_z0, c * d_h_d_z0], 1e-6);
}

#[test]
fn at_ratio_one_ppo_gives_the_a2c_gradient() {
    // The first minibatch of PPO's first epoch: the rollout's log-probabilities and values are
    // the current ones, so nothing is clipped and the clipped loss has the plain loss's gradient.
    let device = Default::default();
    for value_hidden in [None, Some(4)] {
        let weights = config(value_hidden).init::<B>(6, &device).weights();
        let mut steps = steps(&weights);
        let mut activations = Activations::default();
        for s in &mut steps {
            s.old_value = weights.forward(&s.active, &mut activations);
            s.old_log_probability = activations.log_probabilities[s.action];
        }
        let (ppo, ppo_terms) = written_out(&weights, &steps, &PPO);
        let (a2c, a2c_terms) = written_out(&weights, &steps, &A2C);
        assert_eq!(ppo_terms.clipped, 0.0);
        assert_eq!(ppo_terms.approx_kl, 0.0);
        assert_close(&ppo, &a2c, 1e-7);
        assert!((ppo_terms.loss - a2c_terms.loss).abs() < 1e-7);
    }
}

#[test]
fn a_value_head_saves_and_loads_and_refuses_other_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let device = Default::default();
    let path = dir.path().join("value.mpk");
    let model = config(Some(7)).init::<B>(7, &device);
    model.value.save(&path).unwrap();
    let fresh = config(Some(7)).init::<B>(8, &device).value;
    let loaded = Value::load_like(fresh, &path, &device).unwrap();
    assert_eq!(loaded.weights(), model.value.weights());

    let other = config(Some(3)).init::<B>(8, &device).value;
    let err = Value::load_like(other, &path, &device).unwrap_err();
    assert!(matches!(err, PolicyError::SizeMismatch { .. }), "{err}");
    std::fs::write(&path, b"not a record").unwrap();
    let fresh = config(Some(7)).init::<B>(8, &device).value;
    let err = Value::load_like(fresh, &path, &device).unwrap_err();
    assert!(matches!(err, PolicyError::Corrupt { .. }), "{err}");
}
