use super::*;
use burn::backend::{Autodiff, NdArray};

type B = NdArray;
type AB = Autodiff<NdArray>;

fn small() -> PolicyConfig {
    PolicyConfig::new().with_input_size(50).with_hidden_size(8)
}

fn observations() -> Vec<Vec<u32>> {
    vec![vec![0, 3, 17, 49], vec![], vec![5, 6, 7, 8, 9, 10, 30]]
}

fn dense<Bk: Backend>(obs: &[Vec<u32>], size: usize, device: &Bk::Device) -> Tensor<Bk, 2> {
    let mut data = vec![0f32; obs.len() * size];
    for (row, active) in obs.iter().enumerate() {
        for &i in active {
            data[row * size + i as usize] = 1.0;
        }
    }
    Tensor::from_data(TensorData::new(data, [obs.len(), size]), device)
}

fn to_vec<Bk: Backend, const D: usize>(t: Tensor<Bk, D>) -> Vec<f32> {
    t.into_data().convert::<f32>().to_vec().unwrap()
}

fn assert_close(a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() <= tol, "{x} vs {y}");
    }
}

#[test]
fn paper_sizes_and_output_shape() {
    let device = Default::default();
    let policy = PolicyConfig::new().init::<B>(1, &device);
    assert_eq!(policy.hidden.weight.dims(), [6400, 200]);
    assert_eq!(policy.output.weight.dims(), [200, 2]);
    let probs = policy.probabilities(Tensor::zeros([3, 6400], &device));
    assert_eq!(probs.dims(), [3, 2]);
}

#[test]
fn probabilities_sum_to_one_and_match_log_probabilities() {
    let device = Default::default();
    let policy = small().init::<B>(2, &device);
    let obs = observations();
    let probs = to_vec(policy.probabilities(dense::<B>(&obs, 50, &device)));
    for row in probs.chunks(2) {
        assert!((row[0] + row[1] - 1.0).abs() < 1e-6);
        assert!(row.iter().all(|&p| p > 0.0 && p < 1.0));
    }
    let log_probs = to_vec(policy.log_probabilities(dense::<B>(&obs, 50, &device)));
    let exp: Vec<f32> = log_probs.iter().map(|l| l.exp()).collect();
    assert_close(&exp, &probs, 1e-6);
}

#[test]
fn initialisation_is_uniform_within_pytorch_bounds_and_seeded() {
    let device = Default::default();
    let policy = PolicyConfig::new().init::<B>(3, &device);
    let bound = 1.0 / 6400f32.sqrt();
    let w = to_vec(policy.hidden.weight.val());
    assert!(w.iter().all(|x| x.abs() <= bound));
    // A uniform draw fills the range: its extremes lie near the bounds, its mean near zero.
    let max = w.iter().cloned().fold(f32::MIN, f32::max);
    assert!(max > 0.99 * bound);
    assert!((w.iter().sum::<f32>() / w.len() as f32).abs() < 0.01 * bound);
    let out_bias = to_vec(policy.output.bias.as_ref().unwrap().val());
    assert!(out_bias.iter().all(|x| x.abs() <= 1.0 / 200f32.sqrt()));

    let same = PolicyConfig::new().init::<B>(3, &device);
    assert_eq!(w, to_vec(same.hidden.weight.val()));
    let other = PolicyConfig::new().init::<B>(4, &device);
    assert_ne!(w, to_vec(other.hidden.weight.val()));
}

#[test]
fn sparse_form_gives_the_dense_probabilities() {
    let device = Default::default();
    let policy = PolicyConfig::new().init::<B>(5, &device);
    let obs: Vec<Vec<u32>> = vec![(0..6400).step_by(97).collect(), vec![6399], vec![]];
    let dense_probs = to_vec(policy.probabilities(dense::<B>(&obs, 6400, &device)));
    let batch = ActiveInputs::new(obs.iter().map(Vec::as_slice), &device);
    assert_eq!(batch.batch_size(), 3);
    let sparse_probs = to_vec(policy.probabilities_sparse(&batch));
    assert_close(&dense_probs, &sparse_probs, 1e-5);
    for (row, active) in obs.iter().enumerate() {
        assert_close(
            &policy.action_probabilities(active),
            &dense_probs[row * 2..row * 2 + 2],
            1e-5,
        );
    }
}

#[test]
fn sparse_and_dense_give_the_same_gradients_under_autodiff() {
    let device = Default::default();
    let policy = small().init::<AB>(6, &device);
    let obs = observations();
    let weights = Tensor::<AB, 2>::from_data(
        TensorData::new(vec![1.0f32, -2.0, 0.5, 0.25, -1.0, 3.0], [3, 2]),
        &device,
    );
    let dense_loss =
        (policy.log_probabilities(dense::<AB>(&obs, 50, &device)) * weights.clone()).sum();
    let batch = ActiveInputs::new(obs.iter().map(Vec::as_slice), &device);
    let sparse_loss = (policy.log_probabilities_sparse(&batch) * weights).sum();
    let g_dense = dense_loss.backward();
    let g_sparse = sparse_loss.backward();
    // All four parameters: the first layer's weights and bias go through the sparse sum.
    let all = |grads: &<AB as burn::tensor::backend::AutodiffBackend>::Gradients| {
        let mut v = to_vec(policy.hidden.weight.grad(grads).unwrap());
        v.extend(to_vec(
            policy.hidden.bias.as_ref().unwrap().grad(grads).unwrap(),
        ));
        v.extend(to_vec(policy.output.weight.grad(grads).unwrap()));
        v.extend(to_vec(
            policy.output.bias.as_ref().unwrap().grad(grads).unwrap(),
        ));
        v
    };
    let (dense, sparse) = (all(&g_dense), all(&g_sparse));
    assert_eq!(dense.len(), 50 * 8 + 8 + 8 * 2 + 2);
    assert!(dense.iter().any(|g| g.abs() > 1e-2));
    assert_close(&dense, &sparse, 1e-5);
}

#[test]
fn save_then_load_gives_identical_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let device = Default::default();
    let policy = small().init::<B>(7, &device);
    let saved = policy.save(&dir.path().join("agent")).unwrap();
    assert_eq!(saved, dir.path().join("agent.mpk"));
    let obs = observations();
    let before = to_vec(policy.probabilities(dense::<B>(&obs, 50, &device)));
    for path in [dir.path().join("agent.mpk"), dir.path().join("agent")] {
        let loaded = Policy::<B>::load(&path, &device).unwrap();
        assert_eq!(loaded.config(), small());
        assert_eq!(
            before,
            to_vec(loaded.probabilities(dense::<B>(&obs, 50, &device)))
        );
    }
    // A folder holding model.mpk loads too.
    policy.save(&dir.path().join("model")).unwrap();
    Policy::<B>::load(dir.path(), &device).unwrap();
}

#[test]
fn missing_corrupt_and_mismatched_records_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let device = Default::default();
    let err = Policy::<B>::load(&dir.path().join("nothing.mpk"), &device).unwrap_err();
    assert!(matches!(err, PolicyError::Missing { .. }), "{err}");

    let policy = small().init::<B>(8, &device);
    let path = policy.save(&dir.path().join("agent")).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = Policy::<B>::load(&path, &device).unwrap_err();
    assert!(matches!(err, PolicyError::Corrupt { .. }), "{err}");
    let message = err.to_string();
    assert!(message.contains("agent.mpk is damaged"), "{message}");
    assert!(!message.contains("0.14"), "{message}");

    // A record made for 8 hidden units under a config that says 16.
    policy.save(&dir.path().join("agent")).unwrap();
    std::fs::write(
        dir.path().join("agent.json"),
        small().with_hidden_size(16).to_string(),
    )
    .unwrap();
    let err = Policy::<B>::load(&path, &device).unwrap_err();
    assert!(matches!(err, PolicyError::SizeMismatch { .. }), "{err}");
    assert!(err.to_string().contains("16 hidden"), "{err}");

    std::fs::write(dir.path().join("agent.json"), "{ not json").unwrap();
    let err = Policy::<B>::load(&path, &device).unwrap_err();
    assert!(matches!(err, PolicyError::BadConfig { .. }), "{err}");
}

#[test]
fn weights_give_the_burn_probabilities() {
    let device = Default::default();
    let policy = PolicyConfig::new().init::<B>(9, &device);
    let weights = policy.weights();
    let mut scratch = Scratch::default();
    let obs: Vec<Vec<u32>> = vec![(0..6400).step_by(151).collect(), vec![0, 6399], vec![]];
    for active in &obs {
        let mut out = [0.0; 2];
        weights.probabilities_into(active, &mut scratch, &mut out);
        assert_close(&out, &policy.action_probabilities(active), 1e-5);
        // And Burn's dense forward, a path that shares nothing with the sparse ones.
        let dense =
            to_vec(policy.probabilities(dense::<B>(std::slice::from_ref(active), 6400, &device)));
        assert_close(&weights.probabilities(active), &dense, 1e-5);
    }
}

#[test]
fn the_written_out_gradient_equals_autodiff_through_the_dense_network() {
    let device = Default::default();
    let config = PolicyConfig::new()
        .with_input_size(50)
        .with_hidden_size(16)
        .with_num_actions(3);
    let policy = config.init::<AB>(10, &device);
    let weights = policy.weights();
    let obs: Vec<Vec<u32>> = vec![vec![0, 3, 17, 49], vec![], vec![5, 6, 7, 30], vec![1, 2, 3]];
    let actions = [0usize, 2, 1, 2];
    let step_weights = [1.5f32, -2.0, 0.25, 3.0];

    let mut gradient = PolicyGradient::zeros_like(&weights);
    let mut hidden = vec![0.0; 16];
    let mut probs = vec![0.0; 3];
    let mut loss = 0.0;
    for t in 0..obs.len() {
        weights.forward_into(&obs[t], &mut hidden, &mut probs);
        loss += weights.accumulate_gradient(
            &mut gradient,
            &obs[t],
            &hidden,
            &probs,
            actions[t],
            step_weights[t],
        );
    }

    // The same loss through Burn's autodiff on dense inputs.
    let log_probs = policy.log_probabilities(dense::<AB>(&obs, 50, &device));
    let mut mask = vec![0f32; obs.len() * 3];
    for t in 0..obs.len() {
        mask[t * 3 + actions[t]] = -step_weights[t];
    }
    let mask = Tensor::<AB, 2>::from_data(TensorData::new(mask, [obs.len(), 3]), &device);
    let burn_loss = (log_probs * mask).sum();
    assert!((burn_loss.clone().into_scalar() - loss).abs() < 1e-5);
    let grads = burn_loss.backward();
    let mut expected = to_vec(policy.hidden.weight.grad(&grads).unwrap());
    expected.extend(to_vec(
        policy.hidden.bias.as_ref().unwrap().grad(&grads).unwrap(),
    ));
    expected.extend(to_vec(policy.output.weight.grad(&grads).unwrap()));
    expected.extend(to_vec(
        policy.output.bias.as_ref().unwrap().grad(&grads).unwrap(),
    ));
    let ours: Vec<f32> = gradient.values().collect();
    assert!(ours.iter().any(|g| g.abs() > 1e-2));
    assert_close(&ours, &expected, 1e-5);

    // And as Burn parameters, keyed by the policy's ids.
    let params = gradient.to_params(&policy);
    let w: Tensor<B, 2> = params.get(policy.hidden.weight.id).unwrap();
    assert_close(&to_vec(w), &expected[..50 * 16], 1e-5);
}
