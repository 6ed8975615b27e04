//! Fused layers as burn backend extensions (burn's `#[backend_extension]`, its "custom operations"),
//! each one forward pass and one autodiff node with a hand-written backward pass on the CPU (flex)
//! backend, where burn composes several:
//! - `linear_relu`: `relu(x W + b)`, which burn runs as a linear node (product, then a broadcast bias
//!   add) and a ReLU node (a second pass forward, a masked copy of the gradient backward);
//! - `squashed_gaussian`: SAC's reparameterised tanh-squashed sample and its log-probability, which is
//!   eighteen tensor operations composed (`squashed_gaussian_composed`).
//!
//! The numbers are the composed ones bit for bit: the products and the row sums are the same flex calls
//! burn's nodes make, the element-wise work the same `f32` operations in the same order in one pass, and
//! the ReLU mask tests the layer's output, which is positive exactly where its input is (tests/agents.rs).
//! Other backends (wgpu) run the composed ops; each function chooses per call.

use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::{ActivationOps, FloatTensorOps, ModuleOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, backend_extension};
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::DType;
use burn::tensor::activation::{relu, tanh};

/// The fused operations, for counting which ran.
#[derive(Clone, Copy, Debug)]
pub enum Fused {
    LinearRelu,
    SquashedGaussian,
}

/// How many fused forward passes have run, in the process and on this thread (the tests that the
/// fused path is the one running: updates run on the pool's threads, a single layer on the caller's).
static CALLS: [AtomicU64; 2] = [AtomicU64::new(0), AtomicU64::new(0)];
thread_local! {
    static HERE: [Cell<u64>; 2] = const { [Cell::new(0), Cell::new(0)] };
}

fn count(op: Fused) {
    CALLS[op as usize].fetch_add(1, Ordering::Relaxed);
    HERE.with(|n| n[op as usize].set(n[op as usize].get() + 1));
}

/// The number of fused forward passes of `op` this process has run.
pub fn calls(op: Fused) -> u64 {
    CALLS[op as usize].load(Ordering::Relaxed)
}

/// The number of fused forward passes of `op` run on the calling thread.
pub fn calls_here(op: Fused) -> u64 {
    HERE.with(|n| n[op as usize].get())
}

#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// `relu(x W + b)`: `x` `[batch, fan_in]`, `weight` `[fan_in, fan_out]`, `bias` `[fan_out]`.
    fn linear_relu(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self>;

    /// SAC's tanh-squashed Gaussian sample and its log-probability, packed `[batch, act_dim + 1]`
    /// (the action in the first `act_dim` columns, `log pi(a|s)` in the last): `mean`, `log_std` and
    /// `noise` `[batch, act_dim]`, `scale` and `bias` `[1, act_dim]` (`squashed_gaussian_composed`).
    fn squashed_gaussian(
        mean: FloatTensor<Self>,
        log_std: FloatTensor<Self>,
        noise: FloatTensor<Self>,
        scale: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
}

/// `relu(l(x))`, fused where the tensors live on the flex backend, composed elsewhere.
pub fn linear_relu(l: &Linear, x: Tensor<2>) -> Tensor<2> {
    let Some(bias) = l.bias.as_ref().filter(|_| on_flex(&x.device())) else {
        return relu(l.forward(x));
    };
    let out = <Dispatch as FusedOps>::linear_relu(
        x.into_dispatch(),
        l.weight.val().into_dispatch(),
        bias.val().into_dispatch(),
    );
    Tensor::from_dispatch(out)
}

/// Whether a device is flex's, with or without autodiff.
fn on_flex(device: &Device) -> bool {
    device.clone().inner() == Device::flex()
}

fn linear_relu_flex(x: FlexTensor, weight: FlexTensor, bias: FlexTensor) -> FlexTensor {
    let product = Flex::linear(x, weight, None);
    if product.dtype() != DType::F32 || !product.is_contiguous() || !bias.is_contiguous() {
        // the composed ops, as burn's linear node and ReLU run them
        let fan_out = bias.layout().shape()[0];
        let bias = Flex::float_reshape(bias, [1, fan_out].into());
        return Flex::relu(Flex::float_add(product, bias));
    }
    count(Fused::LinearRelu);
    add_bias_relu(product, &bias)
}

/// `max(v + b, 0)` row by row, in place (the product is a fresh buffer); NaN stays NaN as in flex's
/// ReLU.
fn add_bias_relu(mut product: FlexTensor, bias: &FlexTensor) -> FlexTensor {
    let bias = bias.storage::<f32>();
    let out = product.storage_mut::<f32>();
    for row in out.chunks_exact_mut(bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            let s = *v + *b;
            *v = if s.is_nan() || s > 0.0 { s } else { 0.0 };
        }
    }
    product
}

/// The backward node of `relu(x W + b)`: the gradient masked by the output once, then burn's linear
/// backward products and bias sum.
#[derive(Debug)]
struct LinearReluBackward;

impl Backward<Flex, 3> for LinearReluBackward {
    /// (x, W, the layer's output)
    type State = (FlexTensor, FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x, weight, output) = ops.state;
        let grad = Flex::relu_backward(output, grad);
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, Flex::linear_x_backward(weight, grad.clone()));
        }
        if let Some(node) = node_w {
            grads.register::<Flex>(node.id, Flex::linear_weight_backward(x, grad.clone()));
        }
        if let Some(node) = node_b {
            grads.register::<Flex>(node.id, Flex::linear_bias_backward(grad));
        }
    }
}

impl<C: CheckpointStrategy> FusedOps for Autodiff<Flex, C> {
    fn linear_relu(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let prep = LinearReluBackward
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful();
        match prep {
            OpsKind::Tracked(prep) => {
                let (x, weight) = (x.into_primitive(), weight.into_primitive());
                let out = Flex::linear_relu(x.clone(), weight.clone(), bias.into_primitive());
                prep.finish((x, weight, out.clone()), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::linear_relu(
                x.into_primitive(),
                weight.into_primitive(),
                bias.into_primitive(),
            )),
        }
    }

    fn squashed_gaussian(
        mean: FloatTensor<Self>,
        log_std: FloatTensor<Self>,
        noise: FloatTensor<Self>,
        scale: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let prep = SquashedBackward
            .prepare::<C>([mean.node(), log_std.node()])
            .compute_bound()
            .stateful();
        let (noise, scale, bias) = (
            noise.into_primitive(),
            scale.into_primitive(),
            bias.into_primitive(),
        );
        match prep {
            OpsKind::Tracked(prep) => {
                let (out, state) = squashed_sample(
                    mean.into_primitive(),
                    log_std.into_primitive(),
                    noise,
                    scale,
                    bias,
                );
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(
                squashed_sample(
                    mean.into_primitive(),
                    log_std.into_primitive(),
                    noise,
                    scale,
                    bias,
                )
                .0,
            ),
        }
    }
}

/// SAC's reparameterised sample as burn composes it, the reference of the fused node and the path off
/// the CPU: `a = tanh(mean + std * noise) * scale + bias` and
/// `log pi = sum_i [N(x_i; mu, sigma) log-density - ln(scale_i (1 - tanh(x_i)^2) + 1e-6)]`.
pub fn squashed_gaussian_composed(
    mean: Tensor<2>,
    log_std: Tensor<2>,
    noise: Tensor<2>,
    scale: &Tensor<2>,
    bias: &Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    let std = log_std.clone().exp();
    let x = mean + std * noise.clone();
    let y = tanh(x);
    let action = y.clone() * scale.clone() + bias.clone();
    // Normal log-density at x = mean + std * noise: -noise^2 / 2 - log_std - ln(2 pi) / 2
    let log_normal = noise.powf_scalar(2.0).mul_scalar(-0.5) - log_std - half_ln_2pi();
    let correction = (scale.clone() * (y.powf_scalar(2.0).neg().add_scalar(1.0)))
        .add_scalar(SQUASH_EPS)
        .log();
    let log_prob = (log_normal - correction).sum_dim(1);
    (action, log_prob)
}

/// `ln(2 pi) / 2`, the Normal log-density's constant.
fn half_ln_2pi() -> f64 {
    0.5 * (2.0 * std::f64::consts::PI).ln()
}
/// The tanh correction's guard against `ln(0)` (CleanRL's 1e-6).
const SQUASH_EPS: f64 = 1e-6;

/// `(action, log pi)` of SAC's sample, one fused node on the CPU backend, composed elsewhere.
pub fn squashed_gaussian(
    mean: Tensor<2>,
    log_std: Tensor<2>,
    noise: Tensor<2>,
    scale: &Tensor<2>,
    bias: &Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    if !on_flex(&mean.device()) {
        return squashed_gaussian_composed(mean, log_std, noise, scale, bias);
    }
    let [batch, act_dim] = mean.dims();
    let packed = Tensor::<2>::from_dispatch(<Dispatch as FusedOps>::squashed_gaussian(
        mean.into_dispatch(),
        log_std.into_dispatch(),
        noise.into_dispatch(),
        scale.clone().into_dispatch(),
        bias.clone().into_dispatch(),
    ));
    let action = packed.clone().slice([0..batch, 0..act_dim]);
    (action, packed.slice([0..batch, act_dim..act_dim + 1]))
}

/// What the sample's backward pass needs, per element `[batch, act_dim]` row-major.
#[derive(Clone, Debug)]
struct Squashed {
    act_dim: usize,
    /// tanh(x)
    y: Vec<f32>,
    /// scale (1 - y^2) + 1e-6, the correction's argument
    u: Vec<f32>,
    std: Vec<f32>,
    noise: Vec<f32>,
    scale: Vec<f32>,
}

/// The element-wise forward pass in burn's order of `f32` operations, and the per-element terms
/// `log N - correction` (summed by flex's own row sum, so the sum's order is flex's).
fn squashed_forward(
    mean: &[f32],
    log_std: &[f32],
    noise: &[f32],
    scale: &[f32],
    bias: &[f32],
) -> (Vec<f32>, Vec<f32>, Squashed) {
    let (n, act_dim) = (mean.len(), scale.len());
    let (mut action, mut terms) = (vec![0f32; n], vec![0f32; n]);
    let mut st = Squashed {
        act_dim,
        y: vec![0f32; n],
        u: vec![0f32; n],
        std: vec![0f32; n],
        noise: noise.to_vec(),
        scale: scale.to_vec(),
    };
    for i in 0..n {
        let (s, ls, z) = (scale[i % act_dim], log_std[i], noise[i]);
        let std = ls.exp();
        let y = (mean[i] + std * z).tanh();
        action[i] = y * s + bias[i % act_dim];
        let log_normal = ((z * z) * -0.5) - ls - half_ln_2pi() as f32;
        let u = (s * (-(y * y) + 1.0)) + SQUASH_EPS as f32;
        terms[i] = log_normal - u.ln();
        (st.y[i], st.u[i], st.std[i]) = (y, u, std);
    }
    (action, terms, st)
}

/// `[action | log pi]` as one `[batch, act_dim + 1]` tensor.
fn pack(action: &[f32], log_prob: &[f32], act_dim: usize) -> FlexTensor {
    let rows = log_prob.len();
    let mut out = Vec::with_capacity(rows * (act_dim + 1));
    for (row, lp) in action.chunks_exact(act_dim).zip(log_prob) {
        out.extend_from_slice(row);
        out.push(*lp);
    }
    FlexTensor::from_data(TensorData::new(out, [rows, act_dim + 1]))
}

/// A tensor's values, contiguous and `f32` (the agent's networks are `f32`).
fn values(t: &FlexTensor) -> Vec<f32> {
    t.to_contiguous().storage::<f32>().to_vec()
}

fn squashed_sample(
    mean: FlexTensor,
    log_std: FlexTensor,
    noise: FlexTensor,
    scale: FlexTensor,
    bias: FlexTensor,
) -> (FlexTensor, Squashed) {
    assert_eq!(mean.dtype(), DType::F32, "SAC's fused sample is f32");
    count(Fused::SquashedGaussian);
    let [batch, act_dim] = mean.layout().shape().dims();
    let (action, terms, st) = squashed_forward(
        &values(&mean),
        &values(&log_std),
        &values(&noise),
        &values(&scale),
        &values(&bias),
    );
    let terms = FlexTensor::from_data(TensorData::new(terms, [batch, act_dim]));
    let log_prob = values(&Flex::float_sum_dim(terms, 1));
    (pack(&action, &log_prob, act_dim), st)
}

impl FusedOps for Flex {
    fn linear_relu(x: FlexTensor, weight: FlexTensor, bias: FlexTensor) -> FlexTensor {
        linear_relu_flex(x, weight, bias)
    }

    fn squashed_gaussian(
        mean: FlexTensor,
        log_std: FlexTensor,
        noise: FlexTensor,
        scale: FlexTensor,
        bias: FlexTensor,
    ) -> FlexTensor {
        squashed_sample(mean, log_std, noise, scale, bias).0
    }
}

/// The gradients of `mean` and `log_std` from the packed output's gradient, each `f32` operation as
/// burn's backward nodes of the composed sample do it. `dy` has three terms, the action's and the two
/// halves of `y^2`'s product, and burn adds them in the order its traversal from the loss reaches their
/// nodes: in SAC's actor loss `alpha log pi - Q(s, a)` the action's term comes first, so it does here (in
/// a loss reached through `log pi` first, `dy` can differ from the composed sample's by a rounding).
fn squashed_backward(grad: &[f32], st: &Squashed) -> (Vec<f32>, Vec<f32>) {
    let a = st.act_dim;
    let n = st.y.len();
    let (mut d_mean, mut d_log_std) = (vec![0f32; n], vec![0f32; n]);
    for i in 0..n {
        let (row, s, y) = (i / a, st.scale[i % a], st.y[i]);
        let (g_action, g_log_prob) = (grad[row * (a + 1) + i % a], grad[row * (a + 1) + a]);
        let d_u = -g_log_prob * (1.0 / st.u[i]);
        let d_square = -(d_u * s);
        let half = d_square * y;
        let d_y = (g_action * s + half) + half;
        let d_x = d_y * (-(y * y) + 1.0);
        d_mean[i] = d_x;
        d_log_std[i] = (d_x * st.noise[i]) * st.std[i] + -g_log_prob;
    }
    (d_mean, d_log_std)
}

#[derive(Debug)]
struct SquashedBackward;

impl Backward<Flex, 2> for SquashedBackward {
    type State = Squashed;

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_mean, node_log_std] = ops.parents;
        let grad = values(&grads.consume::<Flex>(&ops.node));
        let (d_mean, d_log_std) = squashed_backward(&grad, &ops.state);
        let shape = [d_mean.len() / ops.state.act_dim, ops.state.act_dim];
        let tensor = |v: Vec<f32>| FlexTensor::from_data(TensorData::new(v, shape));
        if let Some(node) = node_mean {
            grads.register::<Flex>(node.id, tensor(d_mean));
        }
        if let Some(node) = node_log_std {
            grads.register::<Flex>(node.id, tensor(d_log_std));
        }
    }
}
