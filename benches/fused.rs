//! Criterion: the fused nodes of `agent::fused` against the composed ops they replace, forward and
//! backward on the CPU (flex) backend at the paper's shapes: a hidden layer `relu(x W + b)` of
//! [256 -> 256] on a batch of 256, and SAC's squashed-Gaussian sample on Hopper's 3 action dimensions
//! (docs/benchmarks.md, "Fused layers").
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use criterion::{Criterion, criterion_group, criterion_main};
use deer::agent::fused::{linear_relu, squashed_gaussian, squashed_gaussian_composed};
use deer::agent::{ActionScale, matrix};
use deer::rng::Rng;

const BATCH: usize = 256;

fn normals(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.normal() as f32).collect()
}

/// One forward and backward pass of the layer, composed or fused.
fn layer_step(layer: &Linear, x: &[f32], device: &Device, fused: bool) -> Tensor<2> {
    let xs = matrix(x, BATCH, device).require_grad();
    let y = if fused {
        linear_relu(layer, xs.clone())
    } else {
        relu(layer.forward(xs.clone()))
    };
    let grads = y.sum().backward();
    xs.grad(&grads).expect("the input's gradient")
}

fn layer(c: &mut Criterion) {
    let device = Device::flex().autodiff();
    device.seed(0);
    let l = LinearConfig::new(256, 256).init(&device);
    let x = normals(&mut Rng::new(1, 1), BATCH * 256);
    for (name, fused) in [("composed", false), ("fused", true)] {
        c.bench_function(&format!("linear_relu_256x256/{name}"), |b| {
            b.iter(|| layer_step(&l, &x, &device, fused))
        });
    }
}

fn sample(c: &mut Criterion) {
    let device = Device::flex().autodiff();
    let act = 3;
    let mut rng = Rng::new(2, 2);
    let (mean, log_std, noise) = (
        normals(&mut rng, BATCH * act),
        normals(&mut rng, BATCH * act),
        normals(&mut rng, BATCH * act),
    );
    let (s, bias) = ActionScale::from_bounds(&vec![[-1.0, 1.0]; act]).tensors(&device);
    for (name, fused) in [("composed", false), ("fused", true)] {
        c.bench_function(&format!("squashed_gaussian_256x3/{name}"), |b| {
            b.iter(|| {
                let m = matrix(&mean, BATCH, &device).require_grad();
                let l = matrix(&log_std, BATCH, &device).require_grad();
                let z = matrix(&noise, BATCH, &device);
                let (a, lp) = if fused {
                    squashed_gaussian(m.clone(), l.clone(), z, &s, &bias)
                } else {
                    squashed_gaussian_composed(m.clone(), l.clone(), z, &s, &bias)
                };
                let grads = (lp.sum() - a.sum()).backward();
                (m.grad(&grads), l.grad(&grads))
            })
        });
    }
}

criterion_group!(benches, layer, sample);
criterion_main!(benches);
