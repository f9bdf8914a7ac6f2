use burn::backend::NdArray;
use rand::{Rng, SeedableRng};

use super::*;
use crate::actor_critic::tests::Step;

/// A network of `inputs` inputs and 3 actions, its value head shared or with 5 units of its own.
fn weights(inputs: usize, value_hidden: Option<usize>) -> ActorCriticWeights {
    ActorCriticConfig::new(
        PolicyConfig::new()
            .with_input_size(inputs)
            .with_hidden_size(24)
            .with_num_actions(3),
    )
    .with_value_hidden_size(value_hidden)
    .init::<NdArray>(7, &Default::default())
    .weights()
}

/// `n` steps of 0 to 30 active inputs each (some none), their rollout log-probabilities and
/// values the current ones moved by up to 0.5, so that some are clipped and some not.
fn steps(weights: &ActorCriticWeights, n: usize, seed: u64) -> Vec<Step> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let inputs = (weights.policy.hidden_weight.len() / weights.policy.hidden_size) as u32;
    let mut activations = Activations::default();
    (0..n)
        .map(|_| {
            let count = rng.random_range(0..=30);
            let mut active: Vec<u32> = (0..count).map(|_| rng.random_range(0..inputs)).collect();
            active.sort_unstable();
            active.dedup();
            let value = weights.forward(&active, &mut activations);
            let action = rng.random_range(0..3);
            Step {
                old_log_probability: activations.log_probabilities[action]
                    + rng.random_range(-0.5..0.5),
                old_value: value + rng.random_range(-0.5..0.5),
                advantage: rng.random_range(-2.0..2.0),
                target: value + rng.random_range(-1.0..1.0),
                action,
                active,
            }
        })
        .collect()
}

fn samples(steps: &[Step]) -> Vec<PpoSample<'_>> {
    steps.iter().map(Step::sample).collect()
}

const LOSS: PpoLoss = PpoLoss {
    clip: Some(0.2),
    value_clip: Some(0.3),
    value_coefficient: 0.5,
    entropy_coefficient: 0.01,
};

fn bits(gradient: &ActorCriticGradient) -> Vec<u32> {
    gradient.values().map(f32::to_bits).collect()
}

/// The norm over every value, as if any row could have been written.
fn dense_norm(gradient: &ActorCriticGradient) -> f64 {
    let mut dense = gradient.clone();
    dense.touched.everything = true;
    dense.norm()
}

#[test]
fn a_minibatch_on_threads_is_its_samples_added_one_after_the_other_to_the_bit() {
    for value_hidden in [None, Some(5)] {
        let network = weights(500, value_hidden);
        let first = steps(&network, 300, 1);
        // The second minibatch has a sample whose inputs are out of order, one of them twice:
        // its samples' forward passes are then each their own.
        let mut second = steps(&network, 77, 2);
        second[5].active = vec![9, 3, 3, 120];
        let weight = 1.0 / 300.0;

        let mut one_by_one = ActorCriticGradient::zeros_like(&network);
        let mut expected = PpoTerms::default();
        for sample in samples(&first) {
            expected += network.accumulate_ppo_gradient(&mut one_by_one, &sample, &LOSS, weight);
        }
        assert!(one_by_one.values().filter(|&g| g != 0.0).count() > 1000);
        let mut again = ActorCriticGradient::zeros_like(&network);
        for sample in samples(&second) {
            network.accumulate_ppo_gradient(&mut again, &sample, &LOSS, weight);
        }

        for threads in [1, 2, 3, 8] {
            let mut gradient = ActorCriticGradient::zeros_like(&network);
            let terms = network.accumulate_ppo_minibatch(
                &mut gradient,
                &samples(&first),
                &LOSS,
                weight,
                threads,
            );
            assert_eq!(terms, expected, "{threads} threads, value {value_hidden:?}");
            assert_eq!(bits(&gradient), bits(&one_by_one), "{threads} threads");
            assert_eq!(gradient.norm().to_bits(), dense_norm(&one_by_one).to_bits());

            // Cleared, it is all zeros, and the next minibatch on it is that minibatch's alone.
            gradient.clear();
            assert!(gradient.values().all(|g| g.to_bits() == 0));
            assert_eq!(gradient.norm(), 0.0);
            network.accumulate_ppo_minibatch(
                &mut gradient,
                &samples(&second),
                &LOSS,
                weight,
                threads,
            );
            assert_eq!(
                bits(&gradient),
                bits(&again),
                "{threads} threads, after a clear"
            );
            assert_eq!(gradient.norm().to_bits(), dense_norm(&again).to_bits());
        }
    }
}

#[test]
fn a_gradient_from_burns_autodiff_is_cleared_everywhere() {
    let network = weights(40, None);
    let mut gradient = ActorCriticGradient::zeros_like(&network);
    // Rows written without being listed, as `add_autodiff` writes them.
    gradient.policy.hidden_weight.fill(1.0);
    gradient.touched.everything = true;
    assert_eq!(
        gradient.norm(),
        (gradient.policy.hidden_weight.len() as f64).sqrt()
    );
    gradient.clear();
    assert!(gradient.values().all(|g| g == 0.0));
    assert!(!gradient.touched.everything);
}

#[test]
fn the_rows_are_split_where_they_halve_the_work() {
    let active: [&[u32]; 3] = [&[0, 1, 2, 3], &[2, 3, 8], &[9]];
    let samples: Vec<PpoSample> = active
        .iter()
        .map(|active| PpoSample {
            active,
            action: 0,
            old_log_probability: 0.0,
            old_value: 0.0,
            advantage: 0.0,
            target: 0.0,
        })
        .collect();
    let mut index = RowIndex::default();
    index.build(&samples, 10);
    assert_eq!(index.rows, [0, 1, 2, 3, 8, 9]);
    assert_eq!(index.samples_of(2), [0, 1]);
    assert_eq!(index.samples_of(9), [2]);
    assert!(index.samples_of(5).is_empty());
    // 8 (row, sample) pairs: rows 0..3 hold 4 of them (1 + 1 + 2), rows 3..10 the other 4.
    assert_eq!(split_rows(&index, 10, 2), [0, 3, 10]);
    assert_eq!(split_rows(&index, 10, 1), [0, 10]);
    index.build(&samples[..0], 10);
    assert_eq!(split_rows(&index, 10, 2), [0, 10]);
    // More threads than rows with work: no empty ranges.
    index.build(&samples[2..], 10);
    assert_eq!(split_rows(&index, 10, 4), [0, 10]);
}
