//! The twin critics as one batched product (what `vmap` over an ensemble gives JAX users): both
//! critics' first layers as one `[in, 2h]` product over the shared input (fused bias and ReLU,
//! `fused::linear_relu`), the later layers as one batched product `[2, B, h] x [2, h, h]`, the loss
//! summed over both (their parameters are disjoint, so each critic's gradient is its own). Built to
//! measure against the composed critics, each on its own thread (`critic_step`), with `deer bench
//! twin`; the trainer keeps the composed critics (docs/benchmarks.md gives the measured figure).
//! Two hidden layers (the paper's and CleanRL's shape), the MSE loss.

use std::time::Instant;

use anyhow::{Result, bail};
use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::activation::relu;
use serde_json::json;

use super::adam::FusedAdam;
use super::fused::linear_relu;
use super::nets::TwinCritic;
use super::weights::TwinWeights;
use super::{Tensors, critic_step, denormals, matrix, to_vec, workers};
use crate::replay::{Batch, CriticLoss};
use crate::rng::Rng;

/// Both critics, stacked: layer 1 `[in, 2h]`, layers 2 and 3 `[2, h, h]` and `[2, h, 1]`.
#[derive(Module, Debug)]
pub struct StackedCritic {
    first: Linear,
    w2: Param<Tensor<3>>,
    b2: Param<Tensor<3>>,
    w3: Param<Tensor<3>>,
    b3: Param<Tensor<3>>,
}

/// One stacked critic step's results, as `critic_step` gives them.
pub struct StackedStep {
    pub critic: StackedCritic,
    pub abs_td: Vec<f32>,
    pub q_min: Vec<f32>,
}

fn tensor<const D: usize>(v: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(v, shape), device)
}

impl StackedCritic {
    /// The same numbers as a twin critic's weights (two hidden layers of one width).
    pub fn from_weights(w: &TwinWeights, device: &Device) -> Result<StackedCritic> {
        let (a, b) = (&w.q1.layers, &w.q2.layers);
        if a.len() != 3 || a[0].fan_out != a[1].fan_out || w.q1.shapes() != w.q2.shapes() {
            bail!("the stacked critic takes two hidden layers of one width");
        }
        let (inp, h) = (a[0].fan_in, a[0].fan_out);
        // layer 1: [in, 2h], critic 1's columns first
        let mut w1 = Vec::with_capacity(inp * 2 * h);
        for r in 0..inp {
            w1.extend_from_slice(&a[0].w[r * h..(r + 1) * h]);
            w1.extend_from_slice(&b[0].w[r * h..(r + 1) * h]);
        }
        let b1 = [a[0].b.clone(), b[0].b.clone()].concat();
        let cat = |i: usize| [a[i].w.clone(), b[i].w.clone()].concat();
        let bias = |i: usize| [a[i].b.clone(), b[i].b.clone()].concat();
        Ok(StackedCritic {
            first: Linear {
                weight: Param::from_tensor(tensor(w1, [inp, 2 * h], device)),
                bias: Some(Param::from_tensor(tensor(b1, [2 * h], device))),
            },
            w2: Param::from_tensor(tensor(cat(1), [2, h, h], device)),
            b2: Param::from_tensor(tensor(bias(1), [2, 1, h], device)),
            w3: Param::from_tensor(tensor(cat(2), [2, h, 1], device)),
            b3: Param::from_tensor(tensor(bias(2), [2, 1, 1], device)),
        })
    }

    /// (Q1(s, a), Q2(s, a)) stacked, `[2, batch, 1]`, from `sa` `[batch, in]`.
    pub fn forward(&self, sa: Tensor<2>) -> Tensor<3> {
        let [n, _] = sa.dims();
        let h = self.w2.dims()[1];
        let h1 = linear_relu(&self.first, sa).reshape([n, 2, h]).swap_dims(0, 1);
        let h2 = relu(h1.matmul(self.w2.val()) + self.b2.val());
        h2.matmul(self.w3.val()) + self.b3.val()
    }

    /// One Adam step on the batch's importance-weighted MSE (Eq. 19) of both critics, with the
    /// composed step's outputs (|TD| as max over the critics, the clipped double-Q minimum).
    pub fn step(
        self,
        opt: &mut burn::optim::ModuleOptimizer,
        lr: f64,
        t: &Tensors,
        y: &Tensor<2>,
    ) -> StackedStep {
        let [n, _] = y.dims();
        let sa = Tensor::cat(vec![t.obs.clone(), t.action.clone()], 1).autodiff();
        let x = self.forward(sa) - y.clone().autodiff().unsqueeze_dim::<3>(0);
        let d = x.clone().detach().inner();
        let d1 = d.clone().narrow(0, 0, 1).reshape([n, 1]);
        let d2 = d.narrow(0, 1, 1).reshape([n, 1]);
        let q_min = to_vec((d1.clone() + y.clone()).min_pair(d2.clone() + y.clone()));
        let abs_td = to_vec(d1.abs().max_pair(d2.abs()));
        let w = t.weight.clone().autodiff().unsqueeze_dim::<3>(0);
        let loss = (x.powf_scalar(2.0) * w).sum().div_scalar(n as f64);
        let grads = GradientsParams::from_grads(loss.backward(), &self);
        StackedStep {
            critic: opt.step(lr, self, grads),
            abs_td,
            q_min,
        }
    }
}

/// A batch of uniform values in [-1, 1] at the given widths.
fn random_batch(n: usize, obs: usize, act: usize, seed: u64) -> Batch {
    let mut rng = Rng::new(seed, 9);
    let mut v = |k: usize| {
        (0..k)
            .map(|_| rng.uniform_range(-1.0, 1.0) as f32)
            .collect::<Vec<_>>()
    };
    Batch {
        obs: v(n * obs),
        action: v(n * act),
        reward: v(n),
        next_obs: v(n * obs),
        done: vec![0.0; n],
    }
}

/// The largest |a - b| over two equally long vectors.
fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max)
}

/// The median of `xs`.
fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// `deer bench twin`: the critic step composed (two critics on two threads, as the trainer runs it)
/// against the stacked one, from the same weights and batch, `rounds` interleaved rounds of `steps`
/// steps each; ms per step, medians and ranges, and the largest difference of the two paths' |TD|
/// after the first step.
pub fn bench_twin(
    obs: usize,
    act: usize,
    hidden: usize,
    batch: usize,
    steps: usize,
    rounds: usize,
) -> Result<serde_json::Value> {
    denormals::flush_on_workers(); // as an update does
    let device = Device::flex().autodiff();
    let inner = device.clone().inner();
    let twin = TwinCritic::new(obs, act, &[hidden, hidden], &device);
    let stacked = StackedCritic::from_weights(&twin.weights(), &device)?;
    let b = random_batch(batch, obs, act, 0);
    let ones = vec![1.0; batch];
    // each step builds its tensors from the batch, as an update does
    let tensors = || (Tensors::new(&b, &ones, &inner), matrix(&b.reward, batch, &inner));
    let lr = 1e-3;
    let (mut opt_a, mut opt_b) = (FusedAdam::module_optimizer(), FusedAdam::module_optimizer());
    let (mut twin, mut stacked) = (Some(twin), Some(stacked));
    let mut composed_step = |k: usize| {
        let mut td = Vec::new();
        for _ in 0..k {
            let s = workers::while_awake(|| {
                let (t, y) = tensors();
                critic_step(twin.take().unwrap(), &mut opt_a, lr, t, y, CriticLoss::Mse)
            });
            twin = Some(s.critic);
            td = s.abs_td;
        }
        td
    };
    let mut stacked_step = |k: usize| {
        let mut td = Vec::new();
        for _ in 0..k {
            let s = workers::while_awake(|| {
                let (t, y) = tensors();
                stacked.take().unwrap().step(&mut opt_b, lr, &t, &y)
            });
            stacked = Some(s.critic);
            td = s.abs_td;
        }
        td
    };
    let (td_a, td_b) = (composed_step(1), stacked_step(1));
    let max_diff = max_abs_diff(&td_a, &td_b);
    composed_step(10);
    stacked_step(10);
    let (mut a, mut s) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        let t0 = Instant::now();
        composed_step(steps);
        a.push(t0.elapsed().as_secs_f64() * 1e3 / steps as f64);
        let t0 = Instant::now();
        stacked_step(steps);
        s.push(t0.elapsed().as_secs_f64() * 1e3 / steps as f64);
    }
    let range = |v: &[f64]| {
        [
            v.iter().copied().fold(f64::MAX, f64::min),
            v.iter().copied().fold(0.0, f64::max),
        ]
    };
    let ratios: Vec<f64> = a.iter().zip(&s).map(|(a, s)| a / s).collect();
    Ok(json!({
        "bench": "twin",
        "obs": obs, "act": act, "hidden": hidden, "batch": batch, "steps": steps, "rounds": rounds,
        "threads": rayon::current_num_threads(),
        "composed_ms_per_step": median(a.clone()), "composed_range": range(&a),
        "stacked_ms_per_step": median(s.clone()), "stacked_range": range(&s),
        "composed_over_stacked": median(ratios.clone()), "ratio_range": range(&ratios),
        "first_step_max_abs_td_difference": max_diff,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The largest |a - b| of two critics' (Q1, Q2) on a batch, relative to the largest |Q|.
    fn gap(twin: &TwinCritic, stacked: &StackedCritic, b: &Batch, inner: &Device) -> f32 {
        let n = b.reward.len();
        let (obs, act) = (matrix(&b.obs, n, inner), matrix(&b.action, n, inner));
        let (q1, q2) = twin.valid().forward(obs.clone(), act.clone());
        let want = [to_vec(q1), to_vec(q2)].concat();
        let sa = Tensor::cat(vec![obs, act], 1);
        let got: Vec<f32> = stacked.valid().forward(sa).into_data().try_into_vec().unwrap();
        let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
        max_abs_diff(&want, &got) / scale
    }

    #[test]
    fn the_stacked_critics_are_the_composed_ones_up_to_summation_order() {
        let (obs, act, h, n) = (11, 3, 64, 128);
        let device = Device::flex().autodiff();
        let inner = device.clone().inner();
        let mut twin = TwinCritic::new(obs, act, &[h, h], &device);
        let mut stacked = StackedCritic::from_weights(&twin.weights(), &device).unwrap();
        let probe = random_batch(n, obs, act, 7);
        assert!(gap(&twin, &stacked, &probe, &inner) < 1e-6);
        // five Adam steps each on the same batches: the same critics after, so the same gradients
        let (mut oa, mut ob) = (FusedAdam::module_optimizer(), FusedAdam::module_optimizer());
        let before = gap(&twin, &stacked, &probe, &inner);
        let start = stacked.clone();
        for k in 0..5 {
            let b = random_batch(n, obs, act, k);
            // unequal weights: Adam would hide a loss that ignored uniform ones (it is scale-free)
            let ones: Vec<f32> = (0..n).map(|i| 0.25 + (i % 4) as f32 * 0.25).collect();
            let y = || matrix(&b.reward, n, &inner);
            let a = critic_step(
                twin,
                &mut oa,
                1e-3,
                Tensors::new(&b, &ones, &inner),
                y(),
                CriticLoss::Mse,
            );
            let s = stacked.step(&mut ob, 1e-3, &Tensors::new(&b, &ones, &inner), &y());
            let td = max_abs_diff(&a.abs_td, &s.abs_td);
            assert!(td < 1e-4, "step {k}: |TD| differs by {td}");
            let qm = max_abs_diff(&a.q_min, &s.q_min);
            assert!(qm < 1e-4, "step {k}: min Q differs by {qm}");
            (twin, stacked) = (a.critic, s.critic);
        }
        let after = gap(&twin, &stacked, &probe, &inner);
        assert!(
            after < 1e-4,
            "after five steps the critics differ by {after} (before {before})"
        );
        // and the steps moved them far beyond that: a comparison of unchanged critics passes anything
        let moved = gap(&twin, &start, &probe, &inner);
        assert!(moved > 100.0 * after.max(1e-6), "moved {moved}, apart {after}");
    }
}
