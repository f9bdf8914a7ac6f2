use burn::backend::NdArray;
use model::{Activations, ActorCriticConfig, InPlaceOptimizer, InPlaceRule, PolicyConfig};

use super::*;
use crate::gae::Next;

fn assert_close(a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol, "at {i}: {x} vs {y}");
    }
}

fn weights(value_hidden: Option<usize>) -> ActorCriticWeights {
    ActorCriticConfig::new(PolicyConfig::new().with_input_size(10).with_hidden_size(6))
        .with_value_hidden_size(value_hidden)
        .init::<NdArray>(3, &Default::default())
        .weights()
}

/// A rollout of two emulators, 4 steps each, played (as the emulators would) with `policy`:
/// the first has a game end at step 1, the second a cut at step 2.
fn rollout(policy: &ActorCriticWeights) -> Vec<Segment> {
    let observations = [
        vec![vec![0, 3], vec![1], vec![], vec![2, 5, 9]],
        vec![vec![4], vec![4, 6], vec![7, 8], vec![0]],
    ];
    let actions: [[usize; 4]; 2] = [[0, 1, 1, 0], [1, 1, 0, 0]];
    let rewards = [[0.0, 1.0, 0.0, -1.0], [1.0, 0.0, 0.0, 1.0]];
    let nexts = [
        [
            Next::Continues,
            Next::Terminated,
            Next::Continues,
            Next::Continues,
        ],
        [
            Next::Continues,
            Next::Continues,
            Next::Truncated(0.3),
            Next::Continues,
        ],
    ];
    let mut activations = Activations::default();
    let emulators = observations
        .into_iter()
        .zip(actions)
        .zip(rewards)
        .zip(nexts);
    emulators
        .map(|(((observations, actions), rewards), nexts)| {
            let mut s = Segment {
                bootstrap: 0.7,
                ..Segment::default()
            };
            for (active, action) in observations.into_iter().zip(actions) {
                let v = policy.forward(&active, &mut activations);
                s.log_probabilities
                    .push(activations.log_probabilities[action]);
                s.observations.push(Observation::from_active(active, 10));
                s.actions.push(action);
                s.values.push(v);
            }
            s.rewards = rewards.to_vec();
            s.nexts = nexts.to_vec();
            s
        })
        .collect()
}

const PPO: PpoLoss = PpoLoss {
    clip: Some(0.1),
    value_clip: Some(0.1),
    value_coefficient: 0.5,
    entropy_coefficient: 0.01,
};

const A2C: PpoLoss = PpoLoss {
    clip: None,
    value_clip: None,
    value_coefficient: 0.5,
    entropy_coefficient: 0.01,
};

#[test]
fn the_batch_holds_each_emulators_gae_in_emulator_order() {
    let policy = weights(None);
    let rollout = rollout(&policy);
    let batch = Batch::new(&rollout, 0.9, 0.8);
    assert_eq!(batch.len(), 8);
    for (k, s) in rollout.iter().enumerate() {
        let a = gae::advantages(&s.rewards, &s.values, &s.nexts, s.bootstrap, 0.9, 0.8);
        assert_eq!(&batch.advantages[k * 4..k * 4 + 4], a.as_slice());
        assert_close(
            &batch.returns[k * 4..k * 4 + 4],
            &gae::returns(&a, &s.values),
            0.0,
        );
        assert_eq!(batch.observations[k * 4 + 1], &s.observations[1]);
    }
}

#[test]
fn ppos_first_minibatch_of_its_first_epoch_gives_the_a2c_gradient() {
    // The rollout's log-probabilities and values are those of the current weights: the ratio
    // is 1 and nothing is clipped, so PPO's first step is A2C's, normalisation included.
    for value_hidden in [None, Some(5)] {
        let policy = weights(value_hidden);
        let rollout = rollout(&policy);
        let batch = Batch::new(&rollout, 0.99, 0.95);
        let mut order: Vec<usize> = (0..batch.len()).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(1));
        for minibatches in [1, 2] {
            let indices = minibatch(&order, 0, minibatches);
            let gradient = |loss: &PpoLoss| {
                let mut g = ActorCriticGradient::zeros_like(&policy);
                let samples = batch.samples(indices, true);
                let terms = minibatch_gradient(&policy, &samples, loss, &mut g, 2);
                (g.values().collect::<Vec<f32>>(), terms)
            };
            let (ppo, ppo_terms) = gradient(&PPO);
            let (a2c, a2c_terms) = gradient(&A2C);
            assert_eq!(ppo_terms.clipped, 0.0);
            assert_eq!(ppo_terms.approx_kl, 0.0);
            assert!(ppo.iter().any(|g| g.abs() > 1e-3));
            assert_close(&ppo, &a2c, 1e-7);
            assert_eq!(ppo_terms.loss, a2c_terms.loss);
        }
    }
}

#[test]
fn a_minibatch_gradient_is_the_mean_of_its_samples() {
    let policy = weights(None);
    let rollout = rollout(&policy);
    let batch = Batch::new(&rollout, 0.99, 0.95);
    let indices = [6, 1, 3];
    let mut together = ActorCriticGradient::zeros_like(&policy);
    let terms = minibatch_gradient(
        &policy,
        &batch.samples(&indices, false),
        &PPO,
        &mut together,
        2,
    );
    let mut summed = ActorCriticGradient::zeros_like(&policy);
    let mut sum = PpoTerms::default();
    for &i in &indices {
        sum += minibatch_gradient(&policy, &batch.samples(&[i], false), &PPO, &mut summed, 1);
    }
    let mean: Vec<f32> = summed.values().map(|g| g / 3.0).collect();
    assert_close(&together.values().collect::<Vec<_>>(), &mean, 1e-6);
    assert!((terms.loss - sum.loss / 3.0).abs() < 1e-6);
}

#[test]
fn the_autodiff_minibatch_loss_gives_the_written_gradient_and_terms() {
    // Through Burn's sparse forward of the module made from the same weights, after a step
    // has moved the weights off the rollout's so that ratios differ from 1 and some terms clip.
    type AB = burn::backend::Autodiff<NdArray>;
    let device = Default::default();
    for value_hidden in [None, Some(5)] {
        let rolled = weights(value_hidden);
        let rollout = rollout(&rolled);
        let batch = Batch::new(&rollout, 0.99, 0.95);
        let mut moved = rolled.clone();
        let mut step = ActorCriticGradient::zeros_like(&rolled);
        minibatch_gradient(
            &rolled,
            &batch.samples(&[0, 2, 5, 7], true),
            &A2C,
            &mut step,
            2,
        );
        let rule = InPlaceRule::Adam {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-8,
        };
        assert!(InPlaceOptimizer::new(rule, &rolled).step(0.05, &mut moved, &step, 1.0, 1));
        let samples = batch.samples(&[7, 1, 3, 4, 6, 0], true);
        for loss in [PPO, A2C] {
            let mut written = ActorCriticGradient::zeros_like(&moved);
            let expected = minibatch_gradient(&moved, &samples, &loss, &mut written, 2);
            let model = moved.to_module::<AB>(&device);
            let (total, terms) = minibatch_loss(&model, &samples, &loss);
            let mut autodiff = ActorCriticGradient::zeros_like(&moved);
            autodiff.add_autodiff(&model, &total.backward());
            let (w, a): (Vec<f32>, Vec<f32>) =
                (written.values().collect(), autodiff.values().collect());
            assert!(w.iter().any(|g| g.abs() > 1e-3));
            assert_close(&a, &w, 2e-5);
            for (x, y) in [
                (terms.loss, expected.loss),
                (terms.policy_loss, expected.policy_loss),
                (terms.value_loss, expected.value_loss),
                (terms.entropy, expected.entropy),
                (terms.approx_kl, expected.approx_kl),
                (terms.clipped, expected.clipped),
            ] {
                assert!((x - y).abs() < 1e-5, "{loss:?}: {terms:?} vs {expected:?}");
            }
        }
        let ppo_terms = minibatch_loss(&moved.to_module::<AB>(&device), &samples, &PPO).1;
        assert!(
            ppo_terms.clipped > 0.0 && ppo_terms.approx_kl > 0.0,
            "{ppo_terms:?}"
        );
    }
}

#[test]
fn minibatches_cover_the_rollout_once_in_near_equal_parts() {
    let order: Vec<usize> = (0..10).rev().collect();
    for count in 1..=10 {
        let parts: Vec<&[usize]> = (0..count).map(|m| minibatch(&order, m, count)).collect();
        let sizes: Vec<usize> = parts.iter().map(|p| p.len()).collect();
        assert_eq!(sizes.iter().sum::<usize>(), 10);
        let (min, max) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
        assert!(max - min <= 1, "{count}: {sizes:?}");
        assert_eq!(parts.concat(), order);
    }
}

#[test]
fn advantages_are_normalised_with_the_sample_standard_deviation() {
    // mean 2.5, sample variance (2.25 + 0.25 + 0.25 + 2.25) / 3.
    let mut a = [1.0, 2.0, 3.0, 4.0];
    normalize_minibatch(&mut a);
    let std = (5.0f32 / 3.0).sqrt();
    assert_close(&a, &[-1.5 / std, -0.5 / std, 0.5 / std, 1.5 / std], 1e-6);
    let mut one = [3.0];
    normalize_minibatch(&mut one);
    assert_eq!(one, [0.0]);
    normalize_minibatch(&mut []);
}

#[test]
fn explained_variance_by_hand() {
    let returns = [1.0, 2.0, 3.0, 4.0];
    assert_eq!(explained_variance(&returns, &returns), 1.0);
    // Values of 0 explain nothing; values off by a constant explain everything.
    assert_eq!(explained_variance(&[0.0; 4], &returns), 0.0);
    assert!((explained_variance(&[2.0, 3.0, 4.0, 5.0], &returns) - 1.0).abs() < 1e-6);
    // Residuals [1, 0, 1, 0]: variance 0.25 against the returns' 1.25.
    let ev = explained_variance(&[0.0, 2.0, 2.0, 4.0], &returns);
    assert!((ev - (1.0 - 0.25 / 1.25)).abs() < 1e-6, "{ev}");
    assert!(explained_variance(&[0.0, 1.0], &[2.0, 2.0]).is_nan());
}

#[test]
fn episodes_are_recorded_by_the_step_they_ended_then_by_emulator() {
    let finished = |step: usize, reward: f32| Finished {
        step,
        steps: 1,
        total_reward: reward,
        info: Default::default(),
    };
    let rollout = vec![
        Segment {
            finished: vec![finished(1, 0.0), finished(5, 1.0)],
            ..Segment::default()
        },
        Segment {
            finished: vec![finished(1, 2.0), finished(3, 3.0)],
            ..Segment::default()
        },
    ];
    let order: Vec<f32> = ended_in_order(&rollout)
        .iter()
        .map(|f| f.total_reward)
        .collect();
    assert_eq!(order, [0.0, 2.0, 3.0, 1.0]);
}

#[test]
fn the_learning_rate_anneals_over_the_further_of_episodes_and_frames() {
    let config = TrainingConfig::new()
        .with_episodes(100)
        .with_max_frames(Some(1000));
    let at = |episodes, total_frames| {
        fraction_done(
            &config,
            &Counters {
                episodes,
                total_frames,
                ..Counters::default()
            },
        )
    };
    assert_eq!(at(0, 0), 0.0);
    assert_eq!(at(50, 100), 0.5);
    assert_eq!(at(10, 750), 0.75);
    assert_eq!(at(200, 0), 1.0);
    let loss = loss_of(&config.clone().with_algorithm(Algorithm::A2c));
    assert_eq!((loss.clip, loss.value_clip), (None, None));
    let loss = loss_of(&config.with_algorithm(Algorithm::Ppo));
    assert_eq!((loss.clip, loss.value_clip), (Some(0.1), Some(0.1)));
}

#[test]
fn the_entropy_bonus_anneals_with_the_learning_rate_only_when_asked() {
    let config = TrainingConfig::new().with_entropy_coef(0.02);
    for remaining in [1.0, 0.75, 0.1, 0.0] {
        assert_eq!(entropy_coefficient(&config, remaining), 0.02);
    }
    let annealed = config.with_anneal_entropy(true);
    assert_eq!(entropy_coefficient(&annealed, 1.0), 0.02);
    assert_eq!(entropy_coefficient(&annealed, 0.75), 0.015);
    assert_eq!(entropy_coefficient(&annealed, 0.0), 0.0);
}
