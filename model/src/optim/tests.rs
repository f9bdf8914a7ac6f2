use burn::backend::{Autodiff, NdArray};
use burn::optim::{AdamConfig, GradientsParams, Optimizer, RmsPropConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::update::normal_or_zero;
use super::*;
use crate::{ActorCritic, ActorCriticConfig, PolicyConfig, PolicyError, PpoLoss, PpoSample};

type AB = Autodiff<NdArray>;

/// Large enough that the first layer (400 x 200) is split across threads.
const INPUTS: usize = 400;

fn network(value_hidden_size: Option<usize>) -> ActorCritic<AB> {
    ActorCriticConfig::new(
        PolicyConfig::new()
            .with_input_size(INPUTS)
            .with_hidden_size(200)
            .with_num_actions(2),
    )
    .with_value_hidden_size(value_hidden_size)
    .init(7, &Default::default())
}

/// The gradient of PPO's loss over a few random samples at `weights`.
fn gradient(weights: &ActorCriticWeights, seed: u64) -> ActorCriticGradient {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let loss = PpoLoss {
        clip: Some(0.1),
        value_clip: None,
        value_coefficient: 0.5,
        entropy_coefficient: 0.01,
    };
    let mut gradient = ActorCriticGradient::zeros_like(weights);
    for _ in 0..8 {
        let active: Vec<u32> = (0..INPUTS as u32)
            .filter(|_| rng.random_bool(0.1))
            .collect();
        let sample = PpoSample {
            active: &active,
            action: rng.random_range(0..2),
            old_log_probability: -0.7,
            old_value: 0.0,
            advantage: rng.random_range(-2.0..2.0),
            target: rng.random_range(-1.0..1.0),
        };
        weights.accumulate_ppo_gradient(&mut gradient, &sample, &loss, 1.0 / 8.0);
    }
    gradient
}

fn assert_close(ours: &ActorCriticWeights, burn: &ActorCriticWeights) {
    let mut ours = ours.clone();
    let mut burn = burn.clone();
    for (part, (a, b)) in ours.parts_mut().iter().zip(burn.parts_mut()).enumerate() {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b.iter()).enumerate() {
            assert!(
                (x - y).abs() <= 1e-6 * (1.0 + y.abs()),
                "part {part}, weight {i}: {x} in place vs {y} by Burn"
            );
        }
    }
}

/// Steps Burn's optimizer and ours along the same gradients, with changing learning rates
/// and clipping factors; each step's weights must agree.
fn holds_to_burn<O: Optimizer<ActorCritic<AB>, AB>>(mut burn: O, rule: InPlaceRule) {
    for value_hidden in [None, Some(16)] {
        let mut model = network(value_hidden);
        let mut weights = model.weights();
        let mut ours = InPlaceOptimizer::new(rule, &weights);
        for step in 0..5 {
            let (learning_rate, scale) = (1e-3 / (step + 1) as f64, [1.0, 0.5][step % 2]);
            let mut gradient = gradient(&weights, step as u64);
            ours.step(learning_rate, &mut weights, &gradient, scale, 2);
            gradient.scale(scale);
            let params: GradientsParams = gradient.to_params(&model);
            model = burn.step(learning_rate, model, params);
            assert_close(&weights, &model.weights());
        }
        assert_eq!(ours.steps(), 5);
    }
}

#[test]
fn adam_in_place_is_burns_adam() {
    let burn = AdamConfig::new()
        .with_beta_1(0.9)
        .with_beta_2(0.999)
        .with_epsilon(1e-8)
        .init();
    let rule = InPlaceRule::Adam {
        beta_1: 0.9,
        beta_2: 0.999,
        epsilon: 1e-8,
    };
    holds_to_burn(burn, rule);
}

#[test]
fn rmsprop_in_place_is_burns_rmsprop() {
    let burn = RmsPropConfig::new()
        .with_alpha(0.99)
        .with_momentum(0.0)
        .with_epsilon(1e-5)
        .init();
    let rule = InPlaceRule::RmsProp {
        alpha: 0.99,
        epsilon: 1e-5,
    };
    holds_to_burn(burn, rule);
}

#[test]
fn one_thread_and_two_give_the_same_weights() {
    let rule = InPlaceRule::Adam {
        beta_1: 0.9,
        beta_2: 0.999,
        epsilon: 1e-8,
    };
    let start = network(None).weights();
    let (mut one, mut two) = (start.clone(), start.clone());
    let (mut a, mut b) = (
        InPlaceOptimizer::new(rule, &start),
        InPlaceOptimizer::new(rule, &start),
    );
    for step in 0..3 {
        let g = gradient(&one, step);
        a.step(1e-3, &mut one, &g, 1.0, 1);
        b.step(1e-3, &mut two, &g, 1.0, 2);
    }
    assert_eq!(one, two);
    assert_eq!(a, b);
}

#[test]
fn a_saved_state_loads_and_goes_on_alike() {
    let rule = InPlaceRule::Adam {
        beta_1: 0.9,
        beta_2: 0.999,
        epsilon: 1e-8,
    };
    let device = Default::default();
    let mut weights = network(Some(16)).weights();
    let mut optimizer = InPlaceOptimizer::new(rule, &weights);
    for step in 0..3 {
        let g = gradient(&weights, step);
        optimizer.step(1e-3, &mut weights, &g, 1.0, 2);
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("optimizer.mpk");
    optimizer.save::<NdArray>(&path, &device).unwrap();
    let fresh = InPlaceOptimizer::new(rule, &weights);
    let loaded = fresh.load::<NdArray>(&path, &device).unwrap();
    assert_eq!(loaded, optimizer);

    // Another network's sizes, and a damaged file, are refused by name.
    let other = InPlaceOptimizer::new(rule, &network(None).weights());
    let err = other.load::<NdArray>(&path, &device).unwrap_err();
    assert!(
        matches!(
            err,
            PolicyError::SizeMismatch { .. } | PolicyError::Corrupt { .. }
        ),
        "{err}"
    );
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = fresh.load::<NdArray>(&path, &device).unwrap_err();
    assert!(matches!(err, PolicyError::Corrupt { .. }), "{err}");
}

#[test]
fn a_step_to_infinity_is_reported() {
    let rule = InPlaceRule::Adam {
        beta_1: 0.9,
        beta_2: 0.999,
        epsilon: 1e-8,
    };
    let mut weights = network(None).weights();
    let mut optimizer = InPlaceOptimizer::new(rule, &weights);
    let g = gradient(&weights, 0);
    assert!(optimizer.step(1e-3, &mut weights, &g, 1.0, 2));
    assert!(!optimizer.step(f64::INFINITY, &mut weights, &g, 1.0, 2));
}

#[test]
fn moments_that_decay_below_the_normal_range_become_zero() {
    // One weight whose gradient turns off: its first moment decays by beta_1 a step, from
    // 0.1 * g = 1e-4 into the subnormal range after about 740 steps (the second moment, by
    // beta_2, much later), and is then 0; until then each step is the formula's.
    let (beta_1, beta_2, epsilon) = (0.9f32, 0.999f32, 1e-8f32);
    let (mut w, mut m, mut v) = ([0.5f32], [0.0f32], [0.0f32]);
    let (mut w_ref, mut m_ref, mut v_ref) = (0.5f32, 0.0f32, 0.0f32);
    let mut zero_from = None;
    for t in 1..=2000u64 {
        let g = if t == 1 { 1e-3 } else { 0.0 };
        let rule = InPlaceRule::Adam {
            beta_1,
            beta_2,
            epsilon,
        };
        let update = Update::new(rule, t, 1e-3, 1.0);
        apply(update, &mut w, &mut m, &mut v, &[g]);
        let Update::Adam {
            factor, epsilon, ..
        } = update
        else {
            unreachable!()
        };
        m_ref = m_ref * beta_1 + g * (1.0 - beta_1);
        v_ref = v_ref * beta_2 + g * g * (1.0 - beta_2);
        w_ref -= (m_ref * factor / (v_ref.sqrt() + epsilon)) * 1e-3;
        if m_ref.is_normal() {
            assert_eq!((w[0], m[0], v[0]), (w_ref, m_ref, v_ref), "step {t}");
        } else {
            assert_eq!(m[0], 0.0, "step {t}: {m_ref:e} is subnormal");
            zero_from.get_or_insert(t);
        }
        assert!(m[0] == 0.0 || m[0].is_normal());
        assert!(v[0] == 0.0 || v[0].is_normal());
    }
    let zero_from = zero_from.expect("the first moment became subnormal");
    assert!((700..800).contains(&zero_from), "{zero_from}");
    // The weight it would have moved by then is below its last bit.
    assert_eq!(w[0], w_ref);
}

#[test]
fn the_vectorised_step_is_the_plain_formula_to_the_bit() {
    // `apply` runs compiled for the widest registers this CPU has; the reference here is the
    // formula one weight at a time. Moments near the subnormal range, weights of every sign
    // and gradients of every size, over a length that leaves a remainder after any lane width.
    let (beta_1, beta_2, epsilon) = (0.9f32, 0.999f32, 1e-8f32);
    let rule = InPlaceRule::Adam {
        beta_1,
        beta_2,
        epsilon,
    };
    let n = 1003;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut draw = |scale: f32| (rng.random::<f32>() * 2.0 - 1.0) * scale;
    let mut w: Vec<f32> = (0..n).map(|_| draw(0.1)).collect();
    let mut m: Vec<f32> = (0..n)
        .map(|i| draw(if i % 3 == 0 { 2e-38 } else { 1e-4 }))
        .collect();
    let mut v: Vec<f32> = (0..n)
        .map(|i| draw(if i % 5 == 0 { 2e-38 } else { 1e-8 }).abs())
        .collect();
    let g: Vec<f32> = (0..n)
        .map(|i| if i % 4 == 0 { 0.0 } else { draw(1e-3) })
        .collect();
    let (mut w_ref, mut m_ref, mut v_ref) = (w.clone(), m.clone(), v.clone());
    for t in [1u64, 2, 50] {
        let update = Update::new(rule, t, 1e-3, 0.7);
        assert!(apply(update, &mut w, &mut m, &mut v, &g));
        let Update::Adam {
            factor, epsilon, ..
        } = update
        else {
            unreachable!()
        };
        for i in 0..n {
            let g = g[i] * 0.7;
            m_ref[i] = normal_or_zero(m_ref[i] * beta_1 + g * (1.0 - beta_1));
            v_ref[i] = normal_or_zero(v_ref[i] * beta_2 + g * g * (1.0 - beta_2));
            w_ref[i] -= (m_ref[i] * factor / (v_ref[i].sqrt() + epsilon)) * 1e-3;
        }
        let bits = |x: &[f32]| x.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&m), bits(&m_ref), "first moments, step {t}");
        assert_eq!(bits(&v), bits(&v_ref), "second moments, step {t}");
        assert_eq!(bits(&w), bits(&w_ref), "weights, step {t}");
    }
}

/// The reference the deferred steps are held to: every weight of every row stepped at every
/// step, as the optimizer did before it deferred any.
fn step_every_row(
    optimizer: &mut InPlaceOptimizer,
    learning_rate: f64,
    weights: &mut ActorCriticWeights,
    gradient: &ActorCriticGradient,
    scale: f32,
) {
    optimizer.steps += 1;
    let update = Update::new(optimizer.rule, optimizer.steps, learning_rate as f32, scale);
    let parts = weights
        .parts_mut()
        .into_iter()
        .zip(optimizer.first.parts_mut())
        .zip(optimizer.second.parts_mut())
        .zip(gradient.parts());
    for (((w, m), v), g) in parts {
        apply(update, w, m, v, g);
    }
}

fn bits(weights: &ActorCriticWeights) -> Vec<u32> {
    let mut weights = weights.clone();
    let parts = weights.parts_mut();
    parts
        .iter()
        .flat_map(|p| p.iter().map(|x| x.to_bits()))
        .collect()
}

#[test]
fn deferred_steps_are_every_step_to_the_bit() {
    // Rows 0-99 are active in most minibatches, rows 100-299 only in the first 300 steps
    // (their first moments then decay to 0, and only their second moments go on: the
    // shortcut), rows 300-399 never. The deferred optimizer brings each minibatch's rows up
    // to date before its gradient reads them, and every row at the end of each update of 4
    // steps; the gradients, weights and moments must be the reference's to the bit.
    let loss = PpoLoss {
        clip: Some(0.1),
        value_clip: None,
        value_coefficient: 0.5,
        entropy_coefficient: 0.01,
    };
    let rules = [
        InPlaceRule::Adam {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-8,
        },
        InPlaceRule::RmsProp {
            alpha: 0.99,
            epsilon: 1e-5,
        },
    ];
    for (rule, value_hidden) in [(rules[0], None), (rules[0], Some(200)), (rules[1], None)] {
        let start = network(value_hidden).weights();
        let (mut deferred_weights, mut reference_weights) = (start.clone(), start.clone());
        let mut deferred = InPlaceOptimizer::new(rule, &start);
        let mut reference = InPlaceOptimizer::new(rule, &start);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let steps = 1200u64;
        for t in 0..steps {
            let actives: Vec<Vec<u32>> = (0..8)
                .map(|_| {
                    (0..300u32)
                        .filter(|&i| {
                            let p = if i < 100 {
                                0.3
                            } else if t < 300 {
                                0.2
                            } else {
                                0.0
                            };
                            rng.random_bool(p)
                        })
                        .collect()
                })
                .collect();
            let samples: Vec<PpoSample> = actives
                .iter()
                .map(|active| PpoSample {
                    active,
                    action: rng.random_range(0..2),
                    old_log_probability: -0.7,
                    old_value: 0.0,
                    advantage: rng.random_range(-2.0..2.0),
                    target: rng.random_range(-1.0..1.0),
                })
                .collect();
            let gradient_at = |weights: &ActorCriticWeights| {
                let mut gradient = ActorCriticGradient::zeros_like(weights);
                for sample in &samples {
                    weights.accumulate_ppo_gradient(&mut gradient, sample, &loss, 1.0 / 8.0);
                }
                gradient
            };
            let active = actives.iter().map(|a| &a[..]);
            assert!(deferred.catch_up_inputs(&mut deferred_weights, active, 2));
            let (g_deferred, g_reference) = (
                gradient_at(&deferred_weights),
                gradient_at(&reference_weights),
            );
            let gradient_bits =
                |g: &ActorCriticGradient| -> Vec<u32> { g.values().map(f32::to_bits).collect() };
            assert_eq!(
                gradient_bits(&g_deferred),
                gradient_bits(&g_reference),
                "{rule:?}, value hidden {value_hidden:?}: the gradient of step {t}"
            );
            let learning_rate = 1e-3 * (1.0 - t as f64 / steps as f64);
            let scale = [1.0, 0.5][t as usize % 2];
            assert!(deferred.step_deferred(
                learning_rate,
                &mut deferred_weights,
                &g_deferred,
                scale,
                2
            ));
            step_every_row(
                &mut reference,
                learning_rate,
                &mut reference_weights,
                &g_reference,
                scale,
            );
            if t % 4 == 3 {
                assert!(!deferred.is_up_to_date());
                assert!(deferred.catch_up(&mut deferred_weights, 2));
                assert!(deferred.is_up_to_date());
                let at = format!("{rule:?}, value hidden {value_hidden:?}, step {t}");
                assert_eq!(bits(&deferred_weights), bits(&reference_weights), "{at}");
                assert_eq!(bits(&deferred.first), bits(&reference.first), "{at}");
                assert_eq!(bits(&deferred.second), bits(&reference.second), "{at}");
            }
        }
        assert_eq!(deferred.steps(), steps);
        // The shortcut was taken: rows 100-299 have no first moment left, but a second.
        let h = start.policy.hidden_size;
        let rows = |part: &[f32], from: usize, to: usize| part[from * h..to * h].to_vec();
        let (m, v) = (
            &deferred.first.policy.hidden_weight,
            &deferred.second.policy.hidden_weight,
        );
        if matches!(rule, InPlaceRule::Adam { .. }) {
            assert!(rows(m, 100, 300).iter().all(|&x| x == 0.0));
            assert!(rows(m, 0, 100).iter().any(|&x| x != 0.0));
        }
        assert!(rows(v, 100, 300).iter().any(|&x| x != 0.0));
        assert!(rows(v, 300, 400).iter().all(|&x| x == 0.0));
    }
}

#[test]
fn a_deferred_optimizer_is_saved_only_up_to_date() {
    let rule = InPlaceRule::Adam {
        beta_1: 0.9,
        beta_2: 0.999,
        epsilon: 1e-8,
    };
    let mut weights = network(None).weights();
    let mut optimizer = InPlaceOptimizer::new(rule, &weights);
    let g = gradient(&weights, 0);
    assert!(optimizer.step_deferred(1e-3, &mut weights, &g, 1.0, 2));
    assert!(!optimizer.is_up_to_date());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("optimizer.mpk");
    let saved = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        optimizer.save::<NdArray>(&path, &Default::default())
    }));
    assert!(saved.is_err(), "saved with rows behind");
    assert!(!path.exists());
    assert!(optimizer.catch_up(&mut weights, 2));
    optimizer
        .save::<NdArray>(&path, &Default::default())
        .unwrap();
}
