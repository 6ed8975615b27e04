//! The whole-buffer priority refresh: |TD| and DoE for every stored transition at once, from plain
//! data (transitions as contiguous f32 arrays, networks as flattened dense layers), so the CPU path
//! here and the WGSL path (`gpu::refresh`) share one input and are compared number for number.
//!
//! For each transition k (insertion id `id_k`):
//! - a' and its noise as the critic's training target draws them at the current gradient step
//!   (`TargetNoise` keyed by the run seed, the step and `id_k`): SAC's online actor with the entropy
//!   term, TD3's target actor with clipped smoothing noise (see `TargetPolicy`),
//! - y = r_k + gamma (1 - terminated_k) (min(Q'1, Q'2)(s'_k, a') [- alpha log pi(a'|s'_k)]),
//! - |TD| = max(|y - Q1(s_k, a_k)|, |y - Q2(s_k, a_k)|) (Eq. 8; the batch |TD| of the same step),
//! - DoE = |min(Q1, Q2)(s_k, a_k) - min(Q1s, Q2s)(s_k, a_k)| against the snapshot (Eq. 10; 0 without).

use burn::prelude::*;
use burn::tensor::activation::{relu, tanh};

use crate::agent::nets::{LOG_STD_MAX, LOG_STD_MIN};
pub use crate::agent::weights::{ActorWeights, Dense, MlpWeights, RefreshNets, TargetPolicy, TwinWeights};
use crate::agent::{matrix, to_vec};
pub use crate::replay::Transitions;
pub use deer_core::adapt::priority::{PriorityParams, RefreshOutput};

/// Where a whole-buffer refresh runs: on the CPU (`CpuRefresh`, here) or elsewhere (the WGSL one in
/// `gpu`, which keeps its own mirror of the transitions, brought up to date before each refresh);
/// every backend gives the same numbers (tests/gpu.rs).
pub trait RefreshBackend: Send {
    /// Where it runs, for logs ("cpu", "gpu (adapter name)").
    fn name(&self) -> String;
    /// Rows [0, n) of the buffer after `inserted` insertions: |TD|, DoE and the leaves p^alpha.
    fn refresh(
        &mut self,
        t: &Transitions,
        inserted: u64,
        nets: &RefreshNets,
        rule: &PriorityParams,
        n: usize,
    ) -> anyhow::Result<(RefreshOutput, Vec<f64>)>;
}

/// The CPU path (`refresh_cpu`), `chunk` transitions per forward pass.
pub struct CpuRefresh {
    pub chunk: usize,
}

impl RefreshBackend for CpuRefresh {
    fn name(&self) -> String {
        "cpu".into()
    }
    fn refresh(
        &mut self,
        t: &Transitions,
        _inserted: u64,
        nets: &RefreshNets,
        rule: &PriorityParams,
        n: usize,
    ) -> anyhow::Result<(RefreshOutput, Vec<f64>)> {
        let out = refresh_cpu(t, nets, self.chunk);
        let leaves = rule.leaves(&out, &t.step[..n]);
        Ok((out, leaves))
    }
}

/// Floating-point operations per transition of one refresh (2 per multiply-add): the actor at s', the
/// two target and two live critics, and two snapshot critics when there is a snapshot.
pub(crate) fn refresh_flops(nets: &RefreshNets) -> f64 {
    let f = |layers: &[&Dense]| layers.iter().map(|d| 2.0 * d.macs() as f64).sum::<f64>();
    let actor = f(&nets.actor.layers());
    let critic: Vec<&Dense> = nets
        .critic
        .q1
        .layers
        .iter()
        .chain(&nets.critic.q2.layers)
        .collect();
    actor + f(&critic) * if nets.snapshot.is_some() { 3.0 } else { 2.0 }
}

struct DenseT {
    w: Tensor<2>,
    b: Tensor<2>,
}

fn upload(d: &Dense, device: &Device) -> DenseT {
    DenseT {
        w: matrix(&d.w, d.fan_in, device),
        b: matrix(&d.b, 1, device),
    }
}

fn mlp(layers: &[DenseT], x: Tensor<2>, relu_last: bool) -> Tensor<2> {
    let last = layers.len() - 1;
    layers.iter().enumerate().fold(x, |x, (i, l)| {
        let y = x.matmul(l.w.clone()) + l.b.clone();
        if i < last || relu_last { relu(y) } else { y }
    })
}

struct Twin {
    q1: Vec<DenseT>,
    q2: Vec<DenseT>,
}

fn twin(t: &TwinWeights, device: &Device) -> Twin {
    Twin {
        q1: t.q1.layers.iter().map(|d| upload(d, device)).collect(),
        q2: t.q2.layers.iter().map(|d| upload(d, device)).collect(),
    }
}

impl Twin {
    fn q(&self, sa: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (mlp(&self.q1, sa.clone(), false), mlp(&self.q2, sa, false))
    }
}

/// The TD target's next action a' for a chunk of next observations, and SAC's log pi(a'|s')
/// (`z`: the target noise, `[rows, act_dim]`).
fn next_action(
    actor: &ActorNet,
    next: Tensor<2>,
    z: Tensor<2>,
    scale: &Tensor<2>,
    bias: &Tensor<2>,
) -> (Tensor<2>, Option<Tensor<2>>) {
    match &actor.heads {
        Some((mean, log_std, _)) => {
            let h = mlp(&actor.trunk, next, true);
            let mu = h.clone().matmul(mean.w.clone()) + mean.b.clone();
            let raw = h.matmul(log_std.w.clone()) + log_std.b.clone();
            let ls = tanh(raw)
                .add_scalar(1.0)
                .mul_scalar(0.5 * (LOG_STD_MAX - LOG_STD_MIN))
                .add_scalar(LOG_STD_MIN);
            // as GaussianActor::sample: x = mu + sigma z, a = tanh(x) scale + bias
            let y = tanh(mu + ls.clone().exp() * z.clone());
            let a = y.clone() * scale.clone() + bias.clone();
            let log_normal =
                z.powf_scalar(2.0).mul_scalar(-0.5) - ls - 0.5 * (2.0 * std::f64::consts::PI).ln();
            let correction = (scale.clone() * (y.powf_scalar(2.0).neg().add_scalar(1.0)))
                .add_scalar(1e-6)
                .log();
            (a, Some((log_normal - correction).sum_dim(1)))
        }
        None => {
            let a = tanh(mlp(&actor.trunk, next, false)) * scale.clone() + bias.clone();
            let (pn, nc) = actor.noise;
            let noise = z.mul_scalar(pn).clamp(-nc, nc) * scale.clone();
            let (lo, hi) = (bias.clone() - scale.clone(), bias.clone() + scale.clone());
            let rows = a.dims()[0];
            let a = (a + noise)
                .max_pair(lo.repeat_dim(0, rows))
                .min_pair(hi.repeat_dim(0, rows));
            (a, None)
        }
    }
}

/// The target policy on a device: the trunk, and SAC's heads and temperature (None: TD3).
struct ActorNet {
    trunk: Vec<DenseT>,
    heads: Option<(DenseT, DenseT, f32)>,
    /// TD3's (policy_noise, noise_clip).
    noise: (f64, f64),
}

fn actor_net(a: &ActorWeights, device: &Device) -> ActorNet {
    let trunk = a.trunk.layers.iter().map(|d| upload(d, device)).collect();
    match &a.policy {
        TargetPolicy::Sac { mean, log_std, alpha } => ActorNet {
            trunk,
            heads: Some((upload(mean, device), upload(log_std, device), *alpha)),
            noise: (0.0, 0.0),
        },
        TargetPolicy::Td3 {
            policy_noise,
            noise_clip,
        } => ActorNet {
            trunk,
            heads: None,
            noise: (*policy_noise as f64, *noise_clip as f64),
        },
    }
}

/// The refresh on burn's CPU backend (flex), `chunk` transitions per forward pass.
pub fn refresh_cpu(t: &Transitions, nets: &RefreshNets, chunk: usize) -> RefreshOutput {
    let device = Device::flex();
    let n = t.len();
    let (od, ad) = (t.obs_dim, t.act_dim);
    let critic = twin(&nets.critic, &device);
    let target = twin(&nets.target, &device);
    let snapshot = nets.snapshot.as_ref().map(|s| twin(s, &device));
    let actor = actor_net(&nets.actor, &device);
    let scale = matrix(&nets.actor.scale, 1, &device);
    let bias = matrix(&nets.actor.bias, 1, &device);
    let mut out = RefreshOutput {
        abs_td: Vec::with_capacity(n),
        doe: Vec::with_capacity(n),
        q_snap: Vec::new(),
    };
    let chunk = chunk.max(1);
    for start in (0..n).step_by(chunk) {
        let end = (start + chunk).min(n);
        let rows = end - start;
        let obs = matrix(&t.obs[start * od..end * od], rows, &device);
        let act = matrix(&t.action[start * ad..end * ad], rows, &device);
        let next = matrix(&t.next_obs[start * od..end * od], rows, &device);
        let r = matrix(&t.reward[start..end], rows, &device);
        let nd: Vec<f32> = t.terminated[start..end].iter().map(|&d| 1.0 - d as f32).collect();
        let not_done = matrix(&nd, rows, &device);
        let z = matrix(&nets.noise.normals(&t.ids[start..end], ad), rows, &device);
        let (next_a, logp) = next_action(&actor, next.clone(), z, &scale, &bias);
        let (t1, t2) = target.q(Tensor::cat(vec![next, next_a], 1));
        let v = match (logp, &actor.heads) {
            (Some(lp), Some((_, _, alpha))) => t1.min_pair(t2) - lp.mul_scalar(*alpha as f64),
            _ => t1.min_pair(t2),
        };
        let y = r + not_done * v.mul_scalar(nets.gamma);
        let sa = Tensor::cat(vec![obs, act], 1);
        let (q1, q2) = critic.q(sa.clone());
        let td = (q1.clone() - y.clone()).abs().max_pair((q2.clone() - y).abs());
        out.abs_td.extend(to_vec(td));
        match &snapshot {
            Some(s) => {
                let (s1, s2) = s.q(sa);
                let snap = s1.min_pair(s2);
                out.doe.extend(to_vec((q1.min_pair(q2) - snap.clone()).abs()));
                out.q_snap.extend(to_vec(snap));
            }
            None => out.doe.extend(std::iter::repeat_n(0.0, rows)),
        }
    }
    out
}

/// The same refresh in float64 with plain loops (the reference the fast paths are checked against;
/// the noise itself is the f32 `TargetNoise`, widened).
pub fn refresh_f64(t: &Transitions, nets: &RefreshNets) -> (Vec<f64>, Vec<f64>) {
    fn dense(d: &Dense, x: &[f64]) -> Vec<f64> {
        (0..d.fan_out)
            .map(|o| {
                d.b[o] as f64
                    + (0..d.fan_in)
                        .map(|i| x[i] * d.w[i * d.fan_out + o] as f64)
                        .sum::<f64>()
            })
            .collect()
    }
    fn run(m: &MlpWeights, x: &[f64], relu_last: bool) -> Vec<f64> {
        let last = m.layers.len() - 1;
        m.layers.iter().enumerate().fold(x.to_vec(), |x, (i, l)| {
            let y = dense(l, &x);
            if i < last || relu_last {
                y.into_iter().map(|v| v.max(0.0)).collect()
            } else {
                y
            }
        })
    }
    let q = |tw: &TwinWeights, sa: &[f64]| (run(&tw.q1, sa, false)[0], run(&tw.q2, sa, false)[0]);
    let (od, ad) = (t.obs_dim, t.act_dim);
    let widen = |v: &[f32]| -> Vec<f64> { v.iter().map(|&x| x as f64).collect() };
    let (sc, bi) = (widen(&nets.actor.scale), widen(&nets.actor.bias));
    let (mut tds, mut does) = (Vec::new(), Vec::new());
    for k in 0..t.len() {
        let s = widen(&t.obs[k * od..(k + 1) * od]);
        let a = widen(&t.action[k * ad..(k + 1) * ad]);
        let s2 = widen(&t.next_obs[k * od..(k + 1) * od]);
        let z: Vec<f64> = (0..ad as u32)
            .map(|j| nets.noise.normal(t.ids[k], j) as f64)
            .collect();
        let (a2, entropy) = match &nets.actor.policy {
            TargetPolicy::Sac { mean, log_std, alpha } => {
                let h = run(&nets.actor.trunk, &s2, true);
                let (mu, raw) = (dense(mean, &h), dense(log_std, &h));
                let mut logp = 0.0;
                let a2: Vec<f64> = (0..ad)
                    .map(|j| {
                        let ls = (raw[j].tanh() + 1.0) * 0.5 * (LOG_STD_MAX - LOG_STD_MIN) + LOG_STD_MIN;
                        let y = (mu[j] + ls.exp() * z[j]).tanh();
                        logp += -0.5 * z[j] * z[j]
                            - ls
                            - 0.5 * (2.0 * std::f64::consts::PI).ln()
                            - (sc[j] * (1.0 - y * y) + 1e-6).ln();
                        y * sc[j] + bi[j]
                    })
                    .collect();
                (a2, *alpha as f64 * logp)
            }
            TargetPolicy::Td3 {
                policy_noise,
                noise_clip,
            } => {
                let pre = run(&nets.actor.trunk, &s2, false);
                let (pn, nc) = (*policy_noise as f64, *noise_clip as f64);
                let a2 = (0..ad)
                    .map(|j| {
                        let a = pre[j].tanh() * sc[j] + bi[j];
                        let noise = (z[j] * pn).clamp(-nc, nc) * sc[j];
                        (a + noise).clamp(bi[j] - sc[j], bi[j] + sc[j])
                    })
                    .collect();
                (a2, 0.0)
            }
        };
        let (t1, t2) = q(&nets.target, &[s2, a2].concat());
        let y =
            t.reward[k] as f64 + nets.gamma as f64 * (1.0 - t.terminated[k] as f64) * (t1.min(t2) - entropy);
        let sa = [s, a].concat();
        let (q1, q2) = q(&nets.critic, &sa);
        tds.push((q1 - y).abs().max((q2 - y).abs()));
        does.push(match &nets.snapshot {
            Some(sn) => {
                let (a1, a2) = q(sn, &sa);
                super::priority::doe(q1.min(q2), a1.min(a2))
            }
            None => 0.0,
        });
    }
    (tds, does)
}
