use burn::backend::{Autodiff, NdArray};
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::prelude::*;
use model::{Policy, PolicyConfig};

use super::*;
use crate::config::OptimizerKind;
use crate::play::{choose_action, ActionChoice};

type B = Autodiff<NdArray>;

/// The loss of `trajectory` and its gradient through Burn's autodiff, chunk by chunk: the
/// reference that [`loss_gradient`] is held to.
fn autodiff_gradients(
    agent: &PolicyAgent<B>,
    trajectory: &Trajectory,
    advantages: &[f32],
) -> (f32, GradientsParams) {
    let mut accumulated = GradientsAccumulator::<Policy<B>>::new();
    let loss = add_autodiff_loss_gradient(agent.policy(), trajectory, advantages, &mut accumulated);
    (loss, accumulated.grads())
}

fn assert_close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
    }
}

#[test]
fn reward_to_go_by_hand() {
    // R4 = -1, R3 = 0 + 0.5(-1), R2 = 1 + 0.5(-0.5), R1 = 0.5(0.75), R0 = 0.5(0.375).
    assert_close(
        &reward_to_go(&[0.0, 0.0, 1.0, 0.0, -1.0], 0.5),
        &[0.1875, 0.375, 0.75, -0.5, -1.0],
    );
    assert_close(&reward_to_go(&[1.0, 1.0, 1.0], 0.99), &[2.9701, 1.99, 1.0]);
    // gamma = 0: each step keeps its own reward; gamma = 1: the sum of what follows.
    assert_close(&reward_to_go(&[1.0, -2.0, 3.0], 0.0), &[1.0, -2.0, 3.0]);
    assert_close(&reward_to_go(&[1.0, -2.0, 3.0], 1.0), &[2.0, 1.0, 3.0]);
    assert!(reward_to_go(&[], 0.99).is_empty());
}

#[test]
fn the_mean_baseline_centres_the_advantages() {
    let returns = reward_to_go(&[0.0, 0.0, -1.0, 0.0, 1.0, 0.0, -1.0], 0.99);
    let centred = advantages(&returns, Baseline::Mean);
    assert!(centred.iter().sum::<f32>().abs() < 1e-5);
    let mean = returns.iter().sum::<f32>() / returns.len() as f32;
    assert_close(
        &centred.iter().map(|a| a + mean).collect::<Vec<_>>(),
        &returns,
    );
    assert_eq!(advantages(&returns, Baseline::None), returns);
}

fn small_policy() -> Policy<B> {
    PolicyConfig::new()
        .with_input_size(4)
        .with_hidden_size(3)
        .init::<B>(1, &Default::default())
}

fn dense_log_probs(policy: &Policy<B>, observations: &[Vec<u32>]) -> Vec<f32> {
    let device = Default::default();
    let mut data = vec![0f32; observations.len() * 4];
    for (row, active) in observations.iter().enumerate() {
        for &i in active {
            data[row * 4 + i as usize] = 1.0;
        }
    }
    let x = Tensor::<B, 2>::from_data(TensorData::new(data, [observations.len(), 4]), &device);
    policy
        .log_probabilities(x)
        .into_data()
        .convert::<f32>()
        .to_vec()
        .unwrap()
}

#[test]
fn the_loss_is_the_summed_formula() {
    let policy = small_policy();
    let observations = vec![vec![0, 2], vec![1], vec![], vec![0, 1, 2, 3]];
    let actions = [0, 1, 1, 0];
    let weights = [2.0, -1.0, 0.5, 3.0];
    let log_probs = dense_log_probs(&policy, &observations);
    let expected: f32 = (0..4)
        .map(|t| -log_probs[t * 2 + actions[t]] * weights[t])
        .sum();
    let loss = policy_loss(&policy, &observed(observations), &actions, &weights).into_scalar();
    assert!((loss - expected).abs() < 1e-5, "{loss} vs {expected}");
}

/// The small policy's observations of these active inputs.
fn observed(active: Vec<Vec<u32>>) -> Vec<Observation> {
    active
        .into_iter()
        .map(|a| Observation::from_active(a, 4))
        .collect()
}

/// A trajectory of the given steps with the activations `policy` gives them.
fn recorded(
    policy: &PolicyWeights,
    observations: Vec<Vec<u32>>,
    actions: Vec<usize>,
) -> Trajectory {
    let (h, a) = (policy.hidden_size(), policy.num_actions());
    let mut trajectory = Trajectory {
        rewards: vec![0.0; actions.len()],
        ..Trajectory::default()
    };
    // An observation holds each active input once, as the policy saw it while sampling.
    trajectory.observations = observed(observations);
    for s in &trajectory.observations {
        let (mut hidden, mut probs) = (vec![0.0; h], vec![0.0; a]);
        policy.forward_into(s.active(), &mut hidden, &mut probs);
        trajectory.hidden.extend(hidden);
        trajectory.probabilities.extend(probs);
    }
    trajectory.actions = actions;
    trajectory
}

#[test]
fn the_one_pass_gradient_equals_autodiff_over_chunks() {
    // Longer than a chunk, so that the autodiff reference accumulates several.
    let n = AUTODIFF_CHUNK + 37;
    let agent = PolicyAgent::new(small_policy(), 1e-2);
    let trajectory = recorded(
        agent.weights(),
        (0..n)
            .map(|t| vec![(t % 4) as u32, ((t / 4) % 4) as u32])
            .collect(),
        (0..n).map(|t| (t / 3) % 2).collect(),
    );
    let weights: Vec<f32> = (0..n).map(|t| ((t % 7) as f32 - 3.0) / 10.0).collect();
    let (loss, ours) = loss_gradient(agent.weights(), &trajectory, &weights);
    let (reference_loss, reference) = autodiff_gradients(&agent, &trajectory, &weights);
    assert!(
        (loss - reference_loss).abs() < 1e-3,
        "{loss} vs {reference_loss}"
    );
    let whole = policy_loss(
        agent.policy(),
        &trajectory.observations,
        &trajectory.actions,
        &weights,
    );
    assert!((loss - whole.into_scalar()).abs() < 1e-3);
    let ours = ours.to_params(agent.policy());
    let policy = agent.policy();
    let get = |g: &GradientsParams| -> Vec<f32> {
        let mut v: Vec<f32> = g
            .get::<NdArray, 2>(policy.hidden.weight.id)
            .unwrap()
            .into_data()
            .to_vec()
            .unwrap();
        v.extend(
            g.get::<NdArray, 2>(policy.output.weight.id)
                .unwrap()
                .into_data()
                .to_vec::<f32>()
                .unwrap(),
        );
        for bias in [&policy.hidden.bias, &policy.output.bias] {
            let id = bias.as_ref().unwrap().id;
            v.extend(
                g.get::<NdArray, 1>(id)
                    .unwrap()
                    .into_data()
                    .to_vec::<f32>()
                    .unwrap(),
            );
        }
        v
    };
    let (a, b) = (get(&ours), get(&reference));
    assert!(a.iter().any(|g| g.abs() > 1e-2));
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-4 * (1.0 + y.abs()), "{x} vs {y}");
    }
}

#[test]
fn an_update_favours_actions_followed_by_positive_return() {
    let mut agent = PolicyAgent::new(small_policy(), 1e-2);
    // In state {0} action 0 was followed by +1; in state {1} action 1 by -1.
    let mut trajectory = recorded(agent.weights(), vec![vec![0], vec![1]], vec![0, 1]);
    trajectory.rewards = vec![1.0, -1.0];
    let probabilities = |agent: &PolicyAgent<B>| {
        (
            agent.weights().probabilities(&[0]),
            agent.weights().probabilities(&[1]),
        )
    };
    let before = probabilities(&agent);
    let advantages = advantages(&reward_to_go(&trajectory.rewards, 0.0), Baseline::None);
    update(&mut agent, &[(&trajectory, &advantages)]).unwrap();
    let after = probabilities(&agent);
    assert!(after.0[0] > before.0[0], "{before:?} -> {after:?}");
    assert!(after.1[1] < before.1[1], "{before:?} -> {after:?}");
    // The sampling copy follows the policy.
    assert_eq!(agent.weights(), &agent.policy().weights());
    assert!(update(&mut agent, &[]).unwrap().is_empty());
}

#[test]
fn reward_to_go_restarting_at_each_point_by_hand() {
    // A point at t = 2 ends the credit from the point at t = 4.
    assert_close(
        &reward_to_go_per_point(&[0.0, 0.0, 1.0, 0.0, -1.0], 0.5),
        &[0.25, 0.5, 1.0, -0.5, -1.0],
    );
    // Without points in between it is the plain reward-to-go.
    assert_close(
        &reward_to_go_per_point(&[0.0, 0.0, 1.0], 0.9),
        &reward_to_go(&[0.0, 0.0, 1.0], 0.9),
    );
}

#[test]
fn normalized_values_have_zero_mean_and_unit_variance() {
    let mut v = vec![1.0, 2.0, 3.0, 10.0];
    normalize(&mut v);
    let mean = v.iter().sum::<f32>() / 4.0;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / 4.0;
    assert!(mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-5);
    let mut same = vec![2.0; 3];
    normalize(&mut same);
    assert_eq!(same, vec![0.0; 3]);
}

#[test]
fn a_batch_update_is_the_update_of_the_summed_losses() {
    let weights = small_policy().weights();
    let first = recorded(&weights, vec![vec![0], vec![1, 2]], vec![0, 1]);
    let second = recorded(&weights, vec![vec![3], vec![0, 3], vec![2]], vec![1, 1, 0]);
    let (wa, wb) = (vec![1.0, -0.5], vec![0.25, 2.0, -1.0]);
    let mut batched = PolicyAgent::new(small_policy(), 1e-2);
    let losses = update(&mut batched, &[(&first, &wa), (&second, &wb)]).unwrap();
    // By hand: the sum of the two gradients, one step.
    let (la, mut ga) = loss_gradient(&weights, &first, &wa);
    let (lb, gb) = loss_gradient(&weights, &second, &wb);
    assert_eq!(losses, vec![la, lb]);
    ga.add(&gb);
    let mut by_hand = PolicyAgent::new(small_policy(), 1e-2);
    by_hand.apply(&ga);
    assert_eq!(batched.weights(), by_hand.weights());
}

/// The first-layer weights of `weights`, in the layout of the gradient's first values
/// (`[input, hidden]`, a row per input).
fn first_layer(weights: &PolicyWeights) -> Vec<f32> {
    let h = weights.hidden_size();
    let units: Vec<Vec<f32>> = (0..h).map(|j| weights.input_weights(j)).collect();
    (0..weights.input_size())
        .flat_map(|i| units.iter().map(move |u| u[i]))
        .collect()
}

/// The first step of an agent with optimizer `kind` on `t` weighted by `w`, on the first
/// layer, with the first layer's gradient.
fn first_layer_step(
    kind: OptimizerKind,
    t: &Trajectory,
    w: &[f32],
    learning_rate: f64,
) -> (Vec<f32>, Vec<f32>) {
    let before = small_policy().weights();
    let (_, gradient) = loss_gradient(&before, t, w);
    let n = before.input_size() * before.hidden_size();
    let gradient: Vec<f32> = gradient.values().take(n).collect();
    let mut agent = PolicyAgent::with_optimizer(small_policy(), learning_rate, kind, None);
    update(&mut agent, &[(t, w)]).unwrap();
    let step = first_layer(agent.weights())
        .iter()
        .zip(first_layer(&before))
        .map(|(a, b)| a - b)
        .collect();
    (step, gradient)
}

#[test]
fn rmsprop_takes_its_own_step() {
    // From zero state, Adam's first step is lr * sign(g); RMSProp's (decay 0.99, no
    // momentum) is lr * g / sqrt(0.01 g^2) = 10 lr * sign(g).
    let weights = small_policy().weights();
    let t = recorded(&weights, vec![vec![0, 1], vec![2]], vec![0, 1]);
    let w = [1.0f32, -1.0];
    let (adam, gradient) = first_layer_step(OptimizerKind::Adam, &t, &w, 1e-3);
    let (rms, _) = first_layer_step(OptimizerKind::Rmsprop, &t, &w, 1e-3);
    let mut compared = 0;
    for ((a, r), g) in adam.iter().zip(&rms).zip(&gradient) {
        if *g != 0.0 {
            assert!((a.abs() - 1e-3).abs() < 1e-5, "adam {a}");
            assert!((r - 10.0 * a).abs() < 1e-4, "rmsprop {r} vs adam {a}");
            compared += 1;
        } else {
            assert_eq!((*a, *r), (0.0, 0.0), "a weight without gradient moved");
        }
    }
    // Inputs 0, 1 and 2 were active, each on some hidden units; input 3 never was.
    let expected = gradient.iter().filter(|g| **g != 0.0).count();
    assert!(
        expected >= 3,
        "too few weights have a gradient: {gradient:?}"
    );
    assert_eq!(compared, expected);
}

#[test]
fn rmsprop_adds_pg_pongs_epsilon_outside_the_square_root() {
    // With gradients near epsilon its value shows: step = -lr g / (sqrt(0.01 g^2) + eps).
    let weights = small_policy().weights();
    let t = recorded(&weights, vec![vec![0, 1], vec![2]], vec![0, 1]);
    let w = [2e-5f32, -2e-5];
    let lr = 1e-3;
    let (rms, gradient) = first_layer_step(OptimizerKind::Rmsprop, &t, &w, lr);
    let mut compared = 0;
    for (r, g) in rms.iter().zip(&gradient) {
        if *g != 0.0 {
            let expected = -(lr as f32) * g / (0.1 * g.abs() + crate::config::RMSPROP_EPSILON);
            assert!(
                (r - expected).abs() < 1e-2 * expected.abs(),
                "step {r}, expected {expected} for gradient {g}"
            );
            compared += 1;
        }
    }
    assert!(compared >= 3);
}

#[test]
fn clipping_scales_a_long_gradient_to_the_limit() {
    let weights = small_policy().weights();
    let t = recorded(&weights, vec![vec![0, 1], vec![2]], vec![0, 1]);
    let w = [100.0f32, -100.0];
    let (_, g) = loss_gradient(&weights, &t, &w);
    let norm = g.norm();
    assert!(norm > 1.0);
    // With RMSProp the step depends on the gradient's scale, so clipping shows.
    let step = |clip| {
        let mut agent =
            PolicyAgent::with_optimizer(small_policy(), 1e-3, OptimizerKind::Rmsprop, clip);
        update(&mut agent, &[(&t, &w)]).unwrap();
        agent.weights().clone()
    };
    assert_eq!(
        step(None),
        step(Some(norm * 2.0)),
        "a shorter gradient is left alone"
    );
    let mut clipped = g.clone();
    clipped.scale((1.0 / norm) as f32);
    assert!((clipped.norm() - 1.0).abs() < 1e-5);
    let mut by_hand =
        PolicyAgent::with_optimizer(small_policy(), 1e-3, OptimizerKind::Rmsprop, None);
    by_hand.apply(&clipped);
    let clipped_step = step(Some(1.0));
    assert_eq!(&clipped_step, by_hand.weights());
}

#[test]
fn greedy_takes_the_most_likely_action_and_sampling_follows_the_distribution() {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    assert_eq!(
        choose_action(&[0.2, 0.7, 0.1], ActionChoice::Greedy, &mut rng),
        1
    );
    let n = 20_000;
    let ones = (0..n)
        .filter(|_| choose_action(&[0.3, 0.7], ActionChoice::Sample, &mut rng) == 1)
        .count();
    assert!((ones as f64 / n as f64 - 0.7).abs() < 0.02);
}

#[test]
fn autodiff_updates_give_the_written_paths_weights() {
    // Two trajectories per update, longer than a chunk, over three updates, with clipping.
    for (kind, clip) in [
        (OptimizerKind::Adam, None),
        (OptimizerKind::Rmsprop, Some(0.5)),
    ] {
        let mut written = PolicyAgent::with_optimizer(small_policy(), 1e-2, kind, clip);
        let mut autodiff = PolicyAgent::with_optimizer(small_policy(), 1e-2, kind, clip);
        for update_index in 0..3 {
            let n = AUTODIFF_CHUNK + 37 + update_index;
            let observations: Vec<Vec<u32>> = (0..n)
                .map(|t| vec![(t % 4) as u32, ((t / 4 + update_index) % 4) as u32])
                .collect();
            let actions: Vec<usize> = (0..n).map(|t| (t / 3 + update_index) % 2).collect();
            let weights: Vec<f32> = (0..n).map(|t| ((t % 7) as f32 - 3.0) / 10.0).collect();
            let mine = |agent: &PolicyAgent<B>| {
                recorded(agent.weights(), observations.clone(), actions.clone())
            };
            let (a, b) = (mine(&written), mine(&written));
            let written_losses = update(&mut written, &[(&a, &weights), (&b, &weights)]).unwrap();
            let (a, b) = (mine(&autodiff), mine(&autodiff));
            let autodiff_losses =
                update_autodiff(&mut autodiff, &[(&a, &weights), (&b, &weights)]).unwrap();
            for (x, y) in written_losses.iter().zip(&autodiff_losses) {
                assert!((x - y).abs() < 1e-3 * (1.0 + y.abs()), "loss {x} vs {y}");
            }
            let (x, y) = (written.weights(), autodiff.weights());
            assert_ne!(first_layer(x), first_layer(&small_policy().weights()));
            for (p, q) in first_layer(x).iter().zip(first_layer(y)) {
                assert!(
                    (p - q).abs() < 1e-5 * (1.0 + q.abs()),
                    "{kind:?}: {p} vs {q}"
                );
            }
            assert_eq!(
                x.probabilities(&[0, 1]).len(),
                y.probabilities(&[0, 1]).len()
            );
            for (p, q) in x
                .probabilities(&[0, 1])
                .iter()
                .zip(y.probabilities(&[0, 1]))
            {
                assert!((p - q).abs() < 1e-5, "{kind:?}: {p} vs {q}");
            }
        }
    }
}

#[test]
fn an_autodiff_loss_that_is_not_finite_stops_the_step() {
    let mut agent = PolicyAgent::new(small_policy(), 1e-2);
    let before = first_layer(agent.weights());
    let t = recorded(agent.weights(), vec![vec![0, 1]; 3], vec![0, 1, 0]);
    let err = update_autodiff(&mut agent, &[(&t, &[f32::NAN, 1.0, 1.0])]).unwrap_err();
    assert!(matches!(err, NotFinite::Gradient { .. }), "{err}");
    assert_eq!(first_layer(agent.weights()), before, "no step was taken");
}
