//! The priority sweep: |TD| and DoE for many transitions at once, from plain data (transitions as
//! contiguous f32 arrays, networks as flattened dense layers), so the CPU path here and a GPU path
//! can share one input and be compared number for number.
//!
//! For each transition k:
//! - a' = the actor's deterministic action at s'_k (SAC: tanh(mean) scaled; TD3: the target actor),
//! - y = r_k + gamma (1 - terminated_k) min(Q'1, Q'2)(s'_k, a')  (no entropy bonus, no smoothing noise:
//!   a noise-free estimate, so a sweep is a pure function of the weights),
//! - |TD| = max(|y - Q1(s_k, a_k)|, |y - Q2(s_k, a_k)|),
//! - DoE = |min(Q1, Q2)(s_k, a_k) - min(Q1s, Q2s)(s_k, a_k)| against the snapshot (0 without one).

use burn::prelude::*;
use burn::tensor::activation::{relu, tanh};

use crate::agent::{matrix, to_vec};

/// One dense layer: `y = x W + b`, W row-major `[fan_in, fan_out]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Dense {
    pub w: Vec<f32>,
    pub b: Vec<f32>,
    pub fan_in: usize,
    pub fan_out: usize,
}

/// Dense layers with ReLU between them (none after the last).
#[derive(Clone, Debug, PartialEq)]
pub struct MlpWeights {
    pub layers: Vec<Dense>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct TwinWeights {
    pub q1: MlpWeights,
    pub q2: MlpWeights,
}

/// The actor's deterministic action: tanh(head(trunk(s))) * scale + bias, where `trunk` ends in a
/// ReLU when `relu_trunk` (SAC's mean head) and `head` is absent for TD3 (the trunk is the net).
#[derive(Clone, Debug, PartialEq)]
pub struct ActorWeights {
    pub trunk: MlpWeights,
    pub head: Option<Dense>,
    pub scale: Vec<f32>,
    pub bias: Vec<f32>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct SweepNets {
    pub critic: TwinWeights,
    pub target: TwinWeights,
    pub snapshot: Option<TwinWeights>,
    pub actor: ActorWeights,
    pub gamma: f32,
}

/// Floating-point operations per transition of one sweep (2 per multiply-add): the actor at s', the
/// two target and two live critics, and two snapshot critics when there is a snapshot.
pub fn sweep_flops(nets: &SweepNets) -> f64 {
    let f = |layers: &[Dense]| {
        layers
            .iter()
            .map(|d| 2.0 * (d.fan_in * d.fan_out) as f64)
            .sum::<f64>()
    };
    let actor = f(&nets.actor.trunk.layers)
        + nets
            .actor
            .head
            .as_ref()
            .map_or(0.0, |h| f(std::slice::from_ref(h)));
    let critic = f(&nets.critic.q1.layers) + f(&nets.critic.q2.layers);
    actor + critic * if nets.snapshot.is_some() { 3.0 } else { 2.0 }
}

/// The transitions to score: rows of the replay buffer's arrays.
#[derive(Clone, Copy, Debug)]
pub struct Transitions<'a> {
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: &'a [f32],
    pub next_obs: &'a [f32],
    pub terminated: &'a [u8],
    /// Global env step at insertion (DEER's pre/post-change split).
    pub step: &'a [u64],
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl Transitions<'_> {
    pub fn len(&self) -> usize {
        self.reward.len()
    }
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }
}

/// What turns a transition's |TD| and DoE into its sum-tree leaf (Eqs. 15-17), as plain data shared by
/// the CPU path and the WGSL sweep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorityParams {
    pub variant: super::Variant,
    /// The newest change point: transitions inserted at or before it are pre-change.
    pub boundary: Option<u64>,
    /// Eq. 16's weight, the live score mapped into [0, 1].
    pub s_weight: f64,
    pub eps: f64,
    /// Eq. 17's exponent.
    pub alpha: f64,
}

impl PriorityParams {
    /// p_k before the exponent (`deer_priority`).
    pub fn priority(&self, inserted_at: u64, doe: f64, abs_td: f64) -> f64 {
        super::priority::deer_priority(
            self.variant,
            self.boundary,
            inserted_at,
            self.s_weight,
            doe,
            abs_td,
            self.eps,
        )
    }

    /// The sum-tree leaf p_k^alpha (Eq. 17's numerator).
    pub fn leaf(&self, inserted_at: u64, doe: f64, abs_td: f64) -> f64 {
        self.priority(inserted_at, doe, abs_td).powf(self.alpha)
    }

    /// Every transition's leaf from a sweep's |TD| and DoE (the CPU path).
    pub fn leaves(&self, out: &SweepOutput, inserted_at: &[u64]) -> Vec<f64> {
        out.abs_td
            .iter()
            .zip(&out.doe)
            .zip(inserted_at)
            .map(|((&td, &d), &at)| self.leaf(at, d as f64, td as f64))
            .collect()
    }
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct SweepOutput {
    pub abs_td: Vec<f32>,
    pub doe: Vec<f32>,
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

/// The sweep on burn's CPU backend (flex), `chunk` transitions per forward pass.
pub fn sweep_cpu(t: &Transitions, nets: &SweepNets, chunk: usize) -> SweepOutput {
    let device = Device::flex();
    let n = t.len();
    let (od, ad) = (t.obs_dim, t.act_dim);
    let critic = twin(&nets.critic, &device);
    let target = twin(&nets.target, &device);
    let snapshot = nets.snapshot.as_ref().map(|s| twin(s, &device));
    let trunk: Vec<DenseT> = nets
        .actor
        .trunk
        .layers
        .iter()
        .map(|d| upload(d, &device))
        .collect();
    let head = nets.actor.head.as_ref().map(|d| upload(d, &device));
    let scale = matrix(&nets.actor.scale, 1, &device);
    let bias = matrix(&nets.actor.bias, 1, &device);
    let mut out = SweepOutput {
        abs_td: Vec::with_capacity(n),
        doe: Vec::with_capacity(n),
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
        // a' = tanh(head(relu(trunk(s'))) or tanh(trunk(s'))) * scale + bias
        let pre = match &head {
            Some(h) => {
                let z = mlp(&trunk, next.clone(), true);
                z.matmul(h.w.clone()) + h.b.clone()
            }
            None => mlp(&trunk, next.clone(), false),
        };
        let next_a = tanh(pre) * scale.clone() + bias.clone();
        let (t1, t2) = target.q(Tensor::cat(vec![next, next_a], 1));
        let y = r + not_done * t1.min_pair(t2).mul_scalar(nets.gamma);
        let sa = Tensor::cat(vec![obs, act], 1);
        let (q1, q2) = critic.q(sa.clone());
        let td = (q1.clone() - y.clone()).abs().max_pair((q2.clone() - y).abs());
        out.abs_td.extend(to_vec(td));
        match &snapshot {
            Some(s) => {
                let (s1, s2) = s.q(sa);
                out.doe.extend(to_vec((q1.min_pair(q2) - s1.min_pair(s2)).abs()));
            }
            None => out.doe.extend(std::iter::repeat_n(0.0, rows)),
        }
    }
    out
}

/// The same sweep in float64 with plain loops (the reference the fast paths are checked against).
pub fn sweep_f64(t: &Transitions, nets: &SweepNets) -> (Vec<f64>, Vec<f64>) {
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
    let (mut tds, mut does) = (Vec::new(), Vec::new());
    for k in 0..t.len() {
        let s: Vec<f64> = t.obs[k * od..(k + 1) * od].iter().map(|&v| v as f64).collect();
        let a: Vec<f64> = t.action[k * ad..(k + 1) * ad].iter().map(|&v| v as f64).collect();
        let s2: Vec<f64> = t.next_obs[k * od..(k + 1) * od]
            .iter()
            .map(|&v| v as f64)
            .collect();
        let pre = match &nets.actor.head {
            Some(h) => dense(h, &run(&nets.actor.trunk, &s2, true)),
            None => run(&nets.actor.trunk, &s2, false),
        };
        let a2: Vec<f64> = pre
            .iter()
            .zip(nets.actor.scale.iter().zip(&nets.actor.bias))
            .map(|(p, (sc, b))| p.tanh() * *sc as f64 + *b as f64)
            .collect();
        let (t1, t2) = q(&nets.target, &[s2, a2].concat());
        let y = t.reward[k] as f64 + nets.gamma as f64 * (1.0 - t.terminated[k] as f64) * t1.min(t2);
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
