//! The policy's per-step forward pass and its per-episode gradient, each in the fast form the
//! training loop uses and in Burn's plain form, on synthetic Pong-like observations
//! (40 active inputs of 6,400). `cargo bench -p model`.

use burn::backend::{Autodiff, NdArray};
use burn::prelude::*;
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use model::{ActiveInputs, PolicyConfig, PolicyGradient};

type B = NdArray;
type AB = Autodiff<NdArray>;

fn observations(n: usize) -> Vec<Vec<u32>> {
    (0..n)
        .map(|t| (0..40).map(|k| ((t * 7 + k * 157) % 6400) as u32).collect())
        .collect()
}

fn dense(obs: &[Vec<u32>], device: &burn::tensor::Device<B>) -> Tensor<B, 2> {
    let mut data = vec![0f32; obs.len() * 6400];
    for (row, active) in obs.iter().enumerate() {
        for &i in active {
            data[row * 6400 + i as usize] = 1.0;
        }
    }
    Tensor::from_data(TensorData::new(data, [obs.len(), 6400]), device)
}

fn forward(c: &mut Criterion) {
    let device = Default::default();
    let policy = PolicyConfig::new().init::<B>(0, &device);
    let weights = policy.weights();
    let obs = observations(1);
    let mut group = c.benchmark_group("forward of one observation");
    let (mut hidden, mut probs) = (vec![0.0; 200], vec![0.0; 2]);
    group.bench_function("copied weights (training loop)", |b| {
        b.iter(|| weights.forward_into(black_box(&obs[0]), &mut hidden, &mut probs))
    });
    group.bench_function("burn sparse", |b| {
        b.iter(|| policy.action_probabilities(black_box(&obs[0])))
    });
    let x = dense(&obs, &device);
    group.bench_function("burn dense", |b| {
        b.iter(|| policy.probabilities(black_box(x.clone())).into_data())
    });
    group.finish();
}

fn gradient(c: &mut Criterion) {
    let device = Default::default();
    let policy = PolicyConfig::new().init::<AB>(0, &device);
    let weights = policy.weights();
    let obs = observations(1000);
    let actions: Vec<usize> = (0..1000).map(|t| t % 2).collect();
    let step_weights: Vec<f32> = (0..1000).map(|t| (t % 5) as f32 - 2.0).collect();
    let (mut hidden, mut probs) = (vec![0.0; 200 * 1000], vec![0.0; 2 * 1000]);
    for t in 0..1000 {
        weights.forward_into(
            &obs[t],
            &mut hidden[t * 200..(t + 1) * 200],
            &mut probs[t * 2..(t + 1) * 2],
        );
    }
    let mut group = c.benchmark_group("gradient of a 1,000-step episode");
    group.sample_size(20);
    group.bench_function("written out (training loop)", |b| {
        b.iter(|| {
            let mut g = PolicyGradient::zeros_like(&weights);
            for t in 0..1000 {
                weights.accumulate_gradient(
                    &mut g,
                    &obs[t],
                    &hidden[t * 200..(t + 1) * 200],
                    &probs[t * 2..(t + 1) * 2],
                    actions[t],
                    step_weights[t],
                );
            }
            g
        })
    });
    group.bench_function("burn autodiff, sparse", |b| {
        b.iter(|| {
            let batch = ActiveInputs::new(obs.iter().map(Vec::as_slice), &device);
            let a: Vec<i64> = actions.iter().map(|&a| a as i64).collect();
            let a = Tensor::<AB, 2, Int>::from_data(TensorData::new(a, [1000, 1]), &device);
            let w = Tensor::<AB, 2>::from_data(
                TensorData::new(step_weights.clone(), [1000, 1]),
                &device,
            );
            let loss = (policy.log_probabilities_sparse(&batch).gather(1, a) * w)
                .sum()
                .neg();
            loss.backward()
        })
    });
    group.finish();
}

criterion_group!(benches, forward, gradient);
criterion_main!(benches);
