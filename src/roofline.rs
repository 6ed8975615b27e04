//! How close the update is to the machine (`deer bench roofline`): the CPU's own FP32 matrix-product
//! peak through the gemm the learner uses (burn-flex calls the `gemm` crate), the FLOPs of one SAC or
//! TD3 update written out product by product, the update's achieved rate as a fraction of that peak,
//! and the time the update's products take alone at its shapes (the rest is everything else:
//! element-wise passes, the optimiser, allocation, threading). DEER's CPU whole-buffer refresh goes
//! on the same roofline.
//!
//! Counting: a dense layer y = x W with x [B, in] and W [in, out] costs 2 B in out FLOPs forward; its
//! backward costs as much again for the weight gradient (dW = x^T dy) and again for the input gradient
//! (dx = dy W^T), which is needed for every layer but a network's first when its input is data.
//! Biases, activations, the loss, Adam and the Polyak averages are element-wise and left out: the
//! count is of products only, so the achieved fraction is a lower bound on how busy the FMA units are.

use std::time::Instant;

use anyhow::Result;
use serde::Serialize;
use serde_json::json;

use crate::agent::Algo;

/// One dense product [m, k] x [k, n], `count` times per update (a fraction where a network trains
/// every `policy_frequency`-th update).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Product {
    pub what: String,
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub count: f64,
}

impl Product {
    pub fn flops(&self) -> f64 {
        2.0 * (self.m * self.k * self.n) as f64 * self.count
    }
}

/// A network's layer widths, input first.
fn widths(input: usize, hidden: &[usize], output: usize) -> Vec<usize> {
    std::iter::once(input)
        .chain(hidden.iter().copied())
        .chain([output])
        .collect()
}

/// The products of one pass over a network of `widths` at batch `b`: `forward`, `weight_grads`
/// (dW = x^T dy per layer) or `input_grads` (dx = dy W^T per layer, the first layer's only when
/// `first` is set: its input is an action the gradient must reach).
fn pass(net: &str, widths: &[usize], b: usize, kind: &str, first: bool, count: f64) -> Vec<Product> {
    widths
        .windows(2)
        .enumerate()
        .filter(|(i, _)| kind != "input_grads" || first || *i > 0)
        .map(|(i, w)| {
            let (input, out) = (w[0], w[1]);
            let (m, k, n) = match kind {
                "forward" => (b, input, out),
                "weight_grads" => (input, b, out),
                _ => (b, out, input),
            };
            Product {
                what: format!("{net} layer {} {kind}", i + 1),
                m,
                k,
                n,
                count,
            }
        })
        .collect()
}

/// Every product of one update of `algo` (deer's SAC and TD3, `src/agent`): SAC's target (the actor
/// on s', both target critics), the twin critics' step, the actor's step (both critics, the action's
/// gradient through them) once per update on average (`policy_frequency` actor steps every
/// `policy_frequency`-th update), and autotune's actor pass; TD3's the same with a deterministic
/// actor, Q1 only in the actor's loss, the actor every `policy_frequency`-th update.
pub fn update_products(
    algo: Algo,
    obs: usize,
    act: usize,
    hidden: &[usize],
    b: usize,
    policy_frequency: usize,
) -> Vec<Product> {
    let critic = widths(obs + act, hidden, 1);
    let (actor, actor_steps) = match algo {
        // the mean and log-std heads as one [h, 2a] layer (the same FLOPs)
        Algo::Sac => (widths(obs, hidden, 2 * act), 1.0),
        Algo::Td3 => (widths(obs, hidden, act), 1.0 / policy_frequency as f64),
    };
    let critics_in_actor_loss = match algo {
        Algo::Sac => 2.0,
        Algo::Td3 => 1.0,
    };
    let mut p = Vec::new();
    p.extend(pass("target actor", &actor, b, "forward", false, 1.0));
    p.extend(pass("target critics", &critic, b, "forward", false, 2.0));
    p.extend(pass("critics", &critic, b, "forward", false, 2.0));
    p.extend(pass("critics", &critic, b, "weight_grads", false, 2.0));
    p.extend(pass("critics", &critic, b, "input_grads", false, 2.0));
    let q = critics_in_actor_loss * actor_steps;
    p.extend(pass(
        "actor step: actor",
        &actor,
        b,
        "forward",
        false,
        actor_steps,
    ));
    p.extend(pass("actor step: critics", &critic, b, "forward", false, q));
    p.extend(pass("actor step: critics", &critic, b, "input_grads", true, q));
    p.extend(pass(
        "actor step: actor",
        &actor,
        b,
        "weight_grads",
        false,
        actor_steps,
    ));
    p.extend(pass(
        "actor step: actor",
        &actor,
        b,
        "input_grads",
        false,
        actor_steps,
    ));
    if algo == Algo::Sac {
        p.extend(pass("autotune: actor", &actor, b, "forward", false, 1.0));
    }
    p
}

pub fn total_flops(p: &[Product]) -> f64 {
    p.iter().map(Product::flops).sum()
}

/// c = a b for row-major a [m, k], b [k, n] through the gemm crate (what burn-flex calls).
fn gemm_into(c: &mut [f32], a: &[f32], b: &[f32], (m, k, n): (usize, usize, usize), par: gemm::Parallelism) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    // SAFETY: the slices hold the m x k, k x n and m x n row-major matrices (checked above) and
    // c does not alias a or b (a &mut borrow).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            1,
            n as isize,
            0.0f32,
            1.0f32,
            false,
            false,
            false,
            par,
        );
    }
}

/// The median seconds of `repeats` runs of `f` after one warm-up.
fn median_secs(repeats: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..repeats)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// The FP32 peak the gemm reaches on this machine: GFLOP/s of an n x n x n product on every rayon
/// thread and on one.
pub fn gemm_peak(n: usize, repeats: usize) -> (f64, f64) {
    let a: Vec<f32> = (0..n * n).map(|i| (i % 7) as f32 * 0.1).collect();
    let mut c = vec![0.0f32; n * n];
    let flops = 2.0 * (n * n * n) as f64;
    let mut rate = |par| flops / median_secs(repeats, || gemm_into(&mut c, &a, &a, (n, n, n), par)) / 1e9;
    let all = rate(gemm::Parallelism::Rayon(0));
    let one = rate(gemm::Parallelism::None);
    (all, one)
}

/// Seconds for the update's products alone, run as the learner runs them: each batch split in two
/// halves on two threads (`grads_in_halves`, `in_halves`), each product on one thread there. Counts
/// are multiples of 1/2 (TD3's delayed actor), so two updates' worth runs and the time is halved.
pub fn products_secs(p: &[Product], repeats: usize) -> f64 {
    let halves: Vec<(Product, usize)> = p
        .iter()
        .map(|x| {
            let wgrad = x.what.ends_with("weight_grads");
            let h = Product {
                m: if wgrad { x.m } else { x.m.div_ceil(2) },
                k: if wgrad { x.k.div_ceil(2) } else { x.k },
                ..x.clone()
            };
            (h, (x.count * 2.0).round() as usize)
        })
        .collect();
    let big = halves
        .iter()
        .map(|(x, _)| (x.m * x.k).max(x.k * x.n).max(x.m * x.n))
        .max()
        .unwrap_or(1);
    let run = || {
        let a = vec![0.5f32; big];
        let b = vec![0.25f32; big];
        let mut c = vec![0.0f32; big];
        for (x, times) in &halves {
            for _ in 0..*times {
                gemm_into(&mut c, &a, &b, (x.m, x.k, x.n), gemm::Parallelism::None);
            }
        }
    };
    median_secs(repeats, || {
        rayon::join(run, run);
    }) / 2.0
}

/// `deer bench roofline`: the peak, the update's FLOPs and achieved fraction for `algo` at a
/// task's shapes, the products' share of the update's time, and the CPU refresh's fraction.
pub fn bench_roofline(
    algo: Algo,
    task: crate::env::Task,
    batch: usize,
    steps: usize,
    size: usize,
    refresh_capacity: usize,
) -> Result<serde_json::Value> {
    let spec = task.spec();
    let cfg = crate::agent::AgentConfig::default();
    let products = update_products(
        algo,
        spec.obs_dim,
        spec.act_dim,
        &cfg.hidden,
        batch,
        cfg.policy_frequency,
    );
    let flops = total_flops(&products);
    let (peak_all, peak_one) = gemm_peak(size, 7);
    let update =
        crate::bench::bench_update(algo, task, crate::agent::device::DeviceChoice::Cpu, batch, steps)?;
    let ms = update["ms_per_step"].as_f64().unwrap_or(f64::NAN);
    let achieved = flops / (ms * 1e-3) / 1e9;
    let products_ms = products_secs(&products, 21) * 1e3;
    let refresh =
        crate::bench::bench_priorities(task, algo, refresh_capacity, crate::gpu::PriorityBackend::Cpu, 3)?;
    let refresh_gflops = refresh["gflops"].as_f64().unwrap_or(f64::NAN);
    Ok(json!({
        "bench": "roofline",
        "algo": algo.name(),
        "task": task.name(),
        "batch": batch,
        "hidden": cfg.hidden,
        "threads": rayon::current_num_threads(),
        "cpu": crate::provenance::Cpu::this(),
        "peak_n": size,
        "peak_gflops_all_threads": peak_all,
        "peak_gflops_one_thread": peak_one,
        "update_mflops": flops / 1e6,
        "update_ms": ms,
        "grad_steps_per_s": 1e3 / ms,
        "achieved_gflops": achieved,
        "fraction_of_peak": achieved / peak_all,
        "products_alone_ms": products_ms,
        "share_in_products": products_ms / ms,
        "refresh_capacity": refresh_capacity,
        "refresh_gflops": refresh_gflops,
        "refresh_fraction_of_peak": refresh_gflops / peak_all,
        "products": products,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SAC at Hopper's shapes counted by hand from the layer widths (obs 11, act 3, [256, 256],
    /// batch 256): P(i, o) = 2 * 256 * i * o; an actor pass A = P(11,256) + P(256,256) + P(256,6)
    /// (forward or weight gradients), a critic pass C = P(14,256) + P(256,256) + P(256,1). Actor
    /// passes: the target's, the actor step's forward and weight gradients, autotune's: 4 A.
    /// Critic passes: two target critics, the step's two forwards and two weight gradients, the
    /// actor step's two forwards and two full input gradients (the action's gradient reaches the
    /// first layer): 10 C. Then the critic step's input gradients without the first layer, twice,
    /// and the actor's without its first layer.
    #[test]
    fn sac_flops_at_hopper_shapes_match_the_hand_count() {
        let p = |i: f64, o: f64| 2.0 * 256.0 * i * o;
        let a = p(11.0, 256.0) + p(256.0, 256.0) + p(256.0, 6.0);
        let c = p(14.0, 256.0) + p(256.0, 256.0) + p(256.0, 1.0);
        let want =
            4.0 * a + 10.0 * c + 2.0 * (p(256.0, 256.0) + p(256.0, 1.0)) + p(256.0, 256.0) + p(256.0, 6.0);
        let got = total_flops(&update_products(Algo::Sac, 11, 3, &[256, 256], 256, 2));
        assert!((got - want).abs() < 1.0, "{got} vs {want}");
        assert!((got / 1e6 - 600.05).abs() < 0.01, "{}", got / 1e6);
    }

    /// TD3's actor trains every second update: its passes and Q1's count half.
    #[test]
    fn td3_counts_the_delayed_actor_at_its_rate() {
        let every = total_flops(&update_products(Algo::Td3, 11, 3, &[256, 256], 256, 1));
        let half = total_flops(&update_products(Algo::Td3, 11, 3, &[256, 256], 256, 2));
        let p = |i: f64, o: f64| 2.0 * 256.0 * i * o;
        let a = p(11.0, 256.0) + p(256.0, 256.0) + p(256.0, 3.0);
        let c = p(14.0, 256.0) + p(256.0, 256.0) + p(256.0, 1.0);
        // the actor step: actor forward + weight grads + input grads (no first layer), Q1 forward
        // and input grads over every layer
        let step = 2.0 * a + (p(256.0, 256.0) + p(256.0, 3.0)) + 2.0 * c;
        assert!((every - half - step / 2.0).abs() < 1.0, "{every} {half} {step}");
    }

    /// The gemm wrapper multiplies row-major matrices (against a naive product).
    #[test]
    fn gemm_into_is_a_row_major_product() {
        let (m, k, n) = (3, 4, 5);
        let a: Vec<f32> = (0..m * k).map(|i| i as f32).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32) * 0.5 - 2.0).collect();
        let mut c = vec![0.0; m * n];
        gemm_into(&mut c, &a, &b, (m, k, n), gemm::Parallelism::None);
        for i in 0..m {
            for j in 0..n {
                let want: f32 = (0..k).map(|t| a[i * k + t] * b[t * n + j]).sum();
                assert!((c[i * n + j] - want).abs() < 1e-4);
            }
        }
    }
}
