//! The agents: SAC and TD3 on burn, trained from the samplers' `TrainBatch`es.
//!
//! Training modules live on an autodiff device; everything that needs no gradient (targets, rollout
//! inference, priority refreshes) runs on its inner device, so no autodiff graph is ever left dangling.

pub mod adam;
pub mod denormals;
pub mod device;
pub mod fused;
pub mod losses;
pub mod nets;
pub mod params;
pub mod policy;
pub mod sac;
pub mod stacked;
pub mod td3;
pub mod weights;
pub mod workers;

use anyhow::{Result, bail};
use burn::module::Module;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::replay::{Batch, TrainBatch};
use crate::rng::Rng;
pub use nets::ActionScale;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    #[default]
    Sac,
    Td3,
}

impl Algo {
    pub fn name(self) -> &'static str {
        match self {
            Algo::Sac => "sac",
            Algo::Td3 => "td3",
        }
    }
}

/// Agent hyperparameters. Defaults: the paper's (hidden [256, 256], learning rates 1e-3, gamma 0.99,
/// batch 256) and CleanRL's for the rest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    pub algo: Algo,
    pub hidden: Vec<usize>,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub gamma: f64,
    /// Polyak factor of the target networks.
    pub tau: f64,
    pub batch_size: usize,
    /// Actor (and TD3 target) updates every this many critic updates (CleanRL: 2).
    pub policy_frequency: usize,
    /// SAC: target critic update every this many critic updates (CleanRL: 1).
    pub target_network_frequency: usize,
    /// SAC: initial entropy coefficient, and whether to tune it (target entropy -act_dim by default).
    pub alpha: f64,
    pub autotune: bool,
    pub alpha_lr: f64,
    pub target_entropy: Option<f64>,
    /// TD3: target policy smoothing noise and its clip, and the exploration noise (fractions of the
    /// action scale).
    pub policy_noise: f64,
    pub noise_clip: f64,
    pub exploration_noise: f64,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            algo: Algo::Sac,
            hidden: vec![256, 256],
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            gamma: 0.99,
            tau: 0.005,
            batch_size: 256,
            policy_frequency: 2,
            target_network_frequency: 1,
            alpha: 0.2,
            autotune: true,
            alpha_lr: 1e-3,
            target_entropy: None,
            policy_noise: 0.2,
            noise_clip: 0.5,
            exploration_noise: 0.1,
        }
    }
}

impl AgentConfig {
    pub fn validate(&self) -> Result<()> {
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            bail!(
                "agent.hidden = {:?}: need at least one layer, every width >= 1",
                self.hidden
            );
        }
        for (name, v) in [
            ("agent.actor_lr", self.actor_lr),
            ("agent.critic_lr", self.critic_lr),
            ("agent.alpha_lr", self.alpha_lr),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                bail!("{name} = {v} must be a positive number");
            }
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            bail!("agent.gamma = {} must be in (0, 1]", self.gamma);
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            bail!("agent.tau = {} must be in (0, 1]", self.tau);
        }
        if self.batch_size == 0 {
            bail!("agent.batch_size must be at least 1");
        }
        if self.policy_frequency == 0 || self.target_network_frequency == 0 {
            bail!("agent.policy_frequency and agent.target_network_frequency must be at least 1");
        }
        if !(self.alpha > 0.0 && self.alpha.is_finite()) {
            bail!("agent.alpha = {} must be positive", self.alpha);
        }
        for (name, v) in [
            ("agent.policy_noise", self.policy_noise),
            ("agent.noise_clip", self.noise_clip),
            ("agent.exploration_noise", self.exploration_noise),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                bail!("{name} = {v} must be >= 0");
            }
        }
        if let Some(t) = self.target_entropy
            && !t.is_finite()
        {
            bail!("agent.target_entropy = {t} must be a finite number (default: -act_dim)");
        }
        Ok(())
    }
}

/// What one update reports (CleanRL's logged figures).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// Each critic's loss and mean Q(s, a) on the last critic batch.
    pub qf1_loss: f32,
    pub qf2_loss: f32,
    pub qf1_values: f32,
    pub qf2_values: f32,
    /// The last actor loss, when the actor trained in this update.
    pub actor_loss: Option<f32>,
    /// SAC's temperature, and its loss when it was tuned in this update.
    pub alpha: f32,
    pub alpha_loss: Option<f32>,
    /// Per batch of the update: max(|TD1|, |TD2|) of each transition (empty for batches that do not
    /// train the critic): the priority signal for PER and LA3P.
    pub abs_td: Vec<Vec<f32>>,
    /// Per batch: min(Q1, Q2)(s, a) of the online critics before the step (DEER's DoE).
    pub q_min: Vec<Vec<f32>>,
}

impl UpdateStats {
    /// CleanRL's `losses/qf_loss`: the mean of the two critics' losses.
    pub fn qf_loss(&self) -> f32 {
        0.5 * (self.qf1_loss + self.qf2_loss)
    }

    /// Take a critic step's figures.
    pub(crate) fn set_critic(&mut self, c: &CriticStep) {
        (self.qf1_loss, self.qf2_loss) = c.losses;
        (self.qf1_values, self.qf2_values) = c.mean_q;
    }
}

/// A batch as tensors on one device.
pub struct Tensors {
    pub obs: Tensor<2>,
    pub action: Tensor<2>,
    pub reward: Tensor<2>,
    pub next_obs: Tensor<2>,
    pub not_done: Tensor<2>,
    pub weight: Tensor<2>,
}

pub fn matrix(v: &[f32], rows: usize, device: &Device) -> Tensor<2> {
    let cols = v.len().checked_div(rows).unwrap_or(0);
    Tensor::from_data(TensorData::new(v.to_vec(), [rows, cols]), device)
}

pub fn to_vec(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("f32 tensor")
}

impl Tensors {
    pub fn new(b: &Batch, weights: &[f32], device: &Device) -> Tensors {
        let n = b.reward.len();
        let not_done: Vec<f32> = b.done.iter().map(|d| 1.0 - d).collect();
        Tensors {
            obs: matrix(&b.obs, n, device),
            action: matrix(&b.action, n, device),
            reward: matrix(&b.reward, n, device),
            next_obs: matrix(&b.next_obs, n, device),
            not_done: matrix(&not_done, n, device),
            weight: matrix(weights, n, device),
        }
    }
}

/// `f` over the rows of `xs` (same row count each) in two halves on two threads, the results
/// concatenated by rows: data parallelism for inference on the inner device (no autodiff graph).
pub(crate) fn in_halves<const K: usize, const R: usize>(
    xs: [Tensor<2>; K],
    f: impl Fn([Tensor<2>; K]) -> [Tensor<2>; R] + Sync,
) -> [Tensor<2>; R] {
    let n = xs[0].dims()[0];
    if n < 64 {
        return f(xs);
    }
    let h = n / 2;
    let part = |lo: usize, hi: usize| xs.clone().map(|x| x.slice(lo..hi));
    let (a, b) = rayon::join(|| f(part(0, h)), || f(part(h, n)));
    let mut b = b.into_iter();
    a.map(|a| Tensor::cat(vec![a, b.next().expect("same arity")], 0))
}

/// A batch-mean loss and its gradient in `module`'s parameters, from the batch's two halves on two
/// threads: `loss(fork, rows)` is the rows' share of the batch loss (their sum over the whole
/// batch's size), computed on a fork of the module (a graph of its own, since burn keeps graphs
/// that share nodes under one lock); the two halves' gradients are added.
pub fn grads_in_halves<M: Module + Sync>(
    module: &M,
    device: &Device,
    n: usize,
    loss: impl Fn(&M, std::ops::Range<usize>) -> Tensor<1> + Sync,
) -> (f32, burn::optim::GradientsParams) {
    let half = |rows: std::ops::Range<usize>| {
        let fork = module.clone().fork(device);
        let l = loss(&fork, rows);
        let value = l.clone().detach().into_scalar::<f32>();
        (
            value,
            burn::optim::GradientsParams::from_grads(l.backward(), &fork),
        )
    };
    if n < 64 {
        return half(0..n);
    }
    let h = n / 2;
    let ((l1, g1), (l2, g2)) = rayon::join(|| half(0..h), || half(h..n));
    (l1 + l2, params::sum_grads(g1, g2, module))
}

/// Standard-normal noise `[rows, cols]` from our own stream (deterministic whatever the backend).
pub(crate) fn normal_noise(rng: &mut Rng, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    let v: Vec<f32> = (0..rows * cols).map(|_| rng.normal() as f32).collect();
    matrix(&v, rows, device)
}

/// One critic gradient step towards the (constant) targets `y` on a batch, with the batch's loss
/// rule. The two critics are independent given y: each one's forward pass, loss and backward pass
/// runs on its own thread, then Adam steps both (per-parameter state, so one optimizer serves both).
/// `t` and `y` are on the inner device: each thread lifts its own copy onto the autodiff device, so
/// the two critics' graphs share no node (burn keeps graphs that share nodes under one lock).
pub(crate) fn critic_step(
    critic: nets::TwinCritic,
    opt: &mut burn::optim::ModuleOptimizer,
    lr: f64,
    t: Tensors,
    y: Tensor<2>,
    rule: crate::replay::CriticLoss,
) -> CriticStep {
    use crate::replay::CriticLoss;
    let sa = Tensor::cat(vec![t.obs, t.action], 1);
    let (q1, q2) = critic.into_parts();
    // Q(s, a) - y on the inner device's data, as an autodiff graph of its own
    let fwd = |q: &nets::Mlp| q.forward(sa.clone().autodiff()) - y.clone().autodiff();
    let (x1, x2) = rayon::join(|| fwd(&q1), || fwd(&q2));
    let (d1, d2) = (x1.clone().detach().inner(), x2.clone().detach().inner());
    let q_min = to_vec((d1.clone() + y.clone()).min_pair(d2.clone() + y.clone()));
    let abs_td = to_vec(d1.clone().abs().max_pair(d2.clone().abs()));
    let mean_q = (
        (d1.clone() + y.clone()).mean().into_scalar::<f32>(),
        (d2.clone() + y).mean().into_scalar::<f32>(),
    );
    // LA3P's PAL normaliser couples the critics through a constant only
    let norm = match rule {
        CriticLoss::Pal { alpha } => Some(losses::pal_normaliser(d1, d2, alpha)),
        _ => None,
    };
    let w = t.weight;
    let back = |q: &nets::Mlp, x: Tensor<2>| {
        let norm = norm.clone().map(|n| n.autodiff());
        let loss = losses::one_critic_loss(rule, x, w.clone().autodiff(), norm);
        let value = loss.clone().detach().into_scalar::<f32>();
        (
            value,
            burn::optim::GradientsParams::from_grads(loss.backward(), q),
        )
    };
    let ((l1, g1), (l2, g2)) = rayon::join(|| back(&q1, x1), || back(&q2, x2));
    let (q1, q2) = (opt.step(lr, q1, g1), opt.step(lr, q2, g2));
    CriticStep {
        critic: nets::TwinCritic::from_parts(q1, q2),
        abs_td,
        q_min,
        mean_q,
        losses: (l1, l2),
    }
}

/// What one critic step gives back.
pub struct CriticStep {
    pub critic: nets::TwinCritic,
    /// max(|TD1|, |TD2|) per transition.
    pub abs_td: Vec<f32>,
    /// min(Q1, Q2) per transition, before the step.
    pub q_min: Vec<f32>,
    /// Mean Q1 and Q2, and each critic's loss.
    pub mean_q: (f32, f32),
    pub losses: (f32, f32),
}

pub enum Agent {
    Sac(Box<sac::Sac>),
    Td3(Box<td3::Td3>),
}

impl Agent {
    /// Build the networks on `device` (an autodiff device is made from it), seeded by `seed`.
    pub fn new(
        cfg: &AgentConfig,
        obs_dim: usize,
        scale: ActionScale,
        device: &Device,
        seed: u64,
    ) -> Result<Agent> {
        cfg.validate()?;
        device.seed(seed);
        // the update runs on rayon's workers (below), which flush subnormals as XLA does
        denormals::flush_on_workers();
        Ok(match cfg.algo {
            Algo::Sac => Agent::Sac(Box::new(sac::Sac::new(cfg, obs_dim, scale, device, seed))),
            Algo::Td3 => Agent::Td3(Box::new(td3::Td3::new(cfg, obs_dim, scale, device, seed))),
        })
    }

    /// Actions for `n` observations (row-major), on the inference (non-autodiff) device:
    /// exploring (SAC samples, TD3 adds Gaussian noise) or deterministic (evaluation).
    pub fn act(&mut self, obs: &[f32], n: usize, explore: bool, rng: &mut Rng) -> Vec<f32> {
        match self {
            Agent::Sac(a) => a.act(obs, n, explore, rng),
            Agent::Td3(a) => a.act(obs, n, explore, rng),
        }
    }

    /// One gradient step over the sampler's batches (each gathered into `data`).
    pub fn update(&mut self, batches: &[TrainBatch], data: &[Batch], rng: &mut Rng) -> Result<UpdateStats> {
        // on a worker of rayon's pool, the other workers polling for its joins (twin critics,
        // batch halves) instead of sleeping between them (`workers`)
        let s = workers::while_awake(|| match self {
            Agent::Sac(a) => a.update(batches, data, rng),
            Agent::Td3(a) => a.update(batches, data, rng),
        })?;
        if !s.qf_loss().is_finite() || s.actor_loss.is_some_and(|l| !l.is_finite()) {
            let actor = s
                .actor_loss
                .map_or("not trained this step".into(), |a| a.to_string());
            bail!(
                "the loss is not finite (critic {}, actor {actor}): training diverged; lower the \
                 learning rates (agent.critic_lr, agent.actor_lr)",
                s.qf_loss()
            );
        }
        Ok(s)
    }

    /// Write the actor as a policy file (`policy.safetensors`) for `task`.
    pub fn export_policy(&self, task: crate::env::Task, path: &std::path::Path) -> Result<()> {
        let spec = task.spec();
        let (algo, hidden, scale) = match self {
            Agent::Sac(a) => (Algo::Sac, a.hidden(), a.scale()),
            Agent::Td3(a) => (Algo::Td3, a.hidden(), a.scale()),
        };
        let meta = policy::PolicyMeta {
            algo,
            task: task.name().into(),
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            hidden,
            action_scale: scale.scale.clone(),
            action_bias: scale.bias.clone(),
        };
        match self {
            Agent::Sac(a) => policy::save_sac(&a.inference_actor(), &meta, path),
            Agent::Td3(a) => policy::save_td3(&a.inference_actor(), &meta, path),
        }
    }

    /// A copy of the online critics on the inner device (DEER's snapshot Q_{i-1}).
    pub fn critic(&self) -> nets::TwinCritic {
        match self {
            Agent::Sac(a) => a.critic(),
            Agent::Td3(a) => a.critic(),
        }
    }

    /// The networks a priority refresh needs, as plain data: online and target critics, the policy
    /// that picks a' (SAC: the actor's mean; TD3: the target actor), and the snapshot if any.
    pub fn refresh_nets(&self, snapshot: Option<&nets::TwinCritic>, gamma: f64) -> weights::RefreshNets {
        let (critic, target, actor, noise) = match self {
            Agent::Sac(a) => a.refresh_parts(),
            Agent::Td3(a) => a.refresh_parts(),
        };
        weights::RefreshNets {
            critic,
            target,
            snapshot: snapshot.map(|s| s.weights()),
            actor,
            gamma: gamma as f32,
            noise,
        }
    }

    /// (Q1(s, a), Q2(s, a)) of the online critics for `n` rows, on the inner device.
    pub fn q_values(&self, obs: &[f32], act: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
        let critic = self.critic();
        let inner = critic.devices()[0].clone();
        let (q1, q2) = critic.forward(matrix(obs, n, &inner), matrix(act, n, &inner));
        (to_vec(q1), to_vec(q2))
    }

    /// Store the whole learner state (networks, targets, optimizers, counters) for a checkpoint.
    pub fn save(&self, w: &mut crate::checkpoint::Writer) -> Result<()> {
        match self {
            Agent::Sac(a) => a.save(w),
            Agent::Td3(a) => a.save(w),
        }
    }

    /// Restore what `save` stored into an agent built from the same config.
    pub fn load(&mut self, r: &crate::checkpoint::Reader) -> Result<()> {
        match self {
            Agent::Sac(a) => a.load(r),
            Agent::Td3(a) => a.load(r),
        }
    }

    /// Every parameter of every network (online and target), for determinism checks.
    pub fn flat_params(&self) -> Vec<f32> {
        match self {
            Agent::Sac(a) => a.flat_params(),
            Agent::Td3(a) => a.flat_params(),
        }
    }
}
