//! TD3 (Fujimoto et al.; CleanRL's `td3_continuous_action.py`): clipped double-Q, target policy
//! smoothing, delayed actor and target updates.

use anyhow::Result;
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::prelude::*;

use super::adam::FusedAdam;
use super::nets::{ActionScale, DetActor, TwinCritic};
use super::params::{flat_params, load_module, load_optimizer, save_module, save_optimizer, soft_update};
use super::weights::{ActorWeights, TwinWeights};
use super::{AgentConfig, Tensors, UpdateStats, critic_step, in_halves, matrix, normal_noise, to_vec};
use crate::checkpoint::{Reader, Writer};
use crate::replay::{Batch, TrainBatch};
use crate::rng::{Rng, TargetNoise};

pub struct Td3 {
    cfg: AgentConfig,
    device: Device,
    inner: Device,
    scale: ActionScale,
    actor: DetActor,
    actor_target: DetActor,
    critic: TwinCritic,
    critic_target: TwinCritic,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    updates: u64,
    /// The run's seed: the TD target's smoothing noise is keyed by it (see `TargetNoise`).
    seed: u64,
    actor_infer: Option<DetActor>,
}

impl Td3 {
    pub fn new(cfg: &AgentConfig, obs_dim: usize, scale: ActionScale, device: &Device, seed: u64) -> Td3 {
        let device = device.clone().autodiff();
        let inner = device.clone().inner();
        let act_dim = scale.scale.len();
        let actor = DetActor::new(obs_dim, act_dim, &cfg.hidden, &device);
        let critic = TwinCritic::new(obs_dim, act_dim, &cfg.hidden, &device);
        Td3 {
            cfg: cfg.clone(),
            scale,
            actor_target: actor.valid(),
            critic_target: critic.valid(),
            actor,
            critic,
            actor_opt: FusedAdam::module_optimizer(),
            critic_opt: FusedAdam::module_optimizer(),
            updates: 0,
            seed,
            actor_infer: None,
            device,
            inner,
        }
    }

    fn infer_actor(&mut self) -> &DetActor {
        if self.actor_infer.is_none() {
            self.actor_infer = Some(self.actor.valid());
        }
        self.actor_infer.as_ref().unwrap()
    }

    /// clamp each column into [low_i, high_i]
    fn clamp_bounds(&self, a: Tensor<2>, device: &Device) -> Tensor<2> {
        let n = self.scale.scale.len();
        let lo = Tensor::from_data(TensorData::new(self.scale.low(), [1, n]), device);
        let hi = Tensor::from_data(TensorData::new(self.scale.high(), [1, n]), device);
        let rows = a.dims()[0];
        a.max_pair(lo.repeat_dim(0, rows))
            .min_pair(hi.repeat_dim(0, rows))
    }

    pub fn act(&mut self, obs: &[f32], n: usize, explore: bool, rng: &mut Rng) -> Vec<f32> {
        let inner = self.inner.clone();
        let (scale, bias) = self.scale.tensors(&inner);
        let act_dim = self.scale.scale.len();
        let noise = explore.then(|| normal_noise(rng, n, act_dim, &inner));
        let obs = matrix(obs, n, &inner);
        let a = self.infer_actor().forward(obs, &scale, &bias);
        let a = match noise {
            Some(z) => self.clamp_bounds(a + z * scale.mul_scalar(self.cfg.exploration_noise), &inner),
            None => a,
        };
        to_vec(a)
    }

    /// y = r + gamma (1 - d) min Q'(s', clip(pi'(s') + clip(noise, -c, c) scale, low, high)), with the
    /// target noise of this step for the batch's transition `ids` (a priority refresh repeats it).
    fn target(&self, b: &Batch, ids: &[u64], batch: u32) -> Tensor<2> {
        let inner = &self.inner;
        let n = b.reward.len();
        let t = Tensors::new(b, &vec![1.0; n], inner);
        let (scale, bias) = self.scale.tensors(inner);
        let z = TargetNoise::new(self.seed, self.updates, batch).normals(ids, self.scale.scale.len());
        let noise = matrix(&z, n, inner)
            .mul_scalar(self.cfg.policy_noise)
            .clamp(-self.cfg.noise_clip, self.cfg.noise_clip)
            * scale.clone();
        let target = &self.actor_target;
        let [pi] = in_halves([t.next_obs.clone()], |[s]| [target.forward(s, &scale, &bias)]);
        let next_a = self.clamp_bounds(pi + noise, inner);
        let (q1, q2) = self.critic_target.forward(t.next_obs, next_a);
        t.reward + t.not_done * q1.min_pair(q2).mul_scalar(self.cfg.gamma)
    }

    pub fn update(&mut self, batches: &[TrainBatch], data: &[Batch], _rng: &mut Rng) -> Result<UpdateStats> {
        let mut stats = UpdateStats {
            abs_td: vec![Vec::new(); batches.len()],
            q_min: vec![Vec::new(); batches.len()],
            alpha: 0.0,
            ..UpdateStats::default()
        };
        let delayed = self.updates.is_multiple_of(self.cfg.policy_frequency as u64);
        let mut actor_trained = false;
        for (k, (tb, b)) in batches.iter().zip(data).enumerate() {
            let n = b.reward.len();
            if let Some(rule) = tb.critic_loss {
                let y = self.target(b, &tb.sample.ids, k as u32);
                let t = Tensors::new(b, &tb.sample.weights, &self.inner);
                let c = critic_step(
                    self.critic.clone(),
                    &mut self.critic_opt,
                    self.cfg.critic_lr,
                    t,
                    y,
                    rule,
                );
                stats.set_critic(&c);
                self.critic = c.critic;
                (stats.abs_td[k], stats.q_min[k]) = (c.abs_td, c.q_min);
            }
            if tb.train_actor && delayed {
                // actor loss -mean Q1(s, pi(s)); the critic's weights are constants here (no
                // weight gradients, only the action's)
                let od = b.obs.len() / n;
                let critic = self.critic.clone().no_grad();
                let device = &self.device;
                let (value, grads) = super::grads_in_halves(&self.actor, device, n, |actor, rows| {
                    let (scale, bias) = self.scale.tensors(device);
                    let critic = critic.clone().fork(device);
                    let obs = matrix(&b.obs[rows.start * od..rows.end * od], rows.len(), device);
                    let a = actor.forward(obs.clone(), &scale, &bias);
                    critic.q1(obs, a).sum().neg().div_scalar(n as f64)
                });
                stats.actor_loss = Some(value);
                self.actor = self.actor_opt.step(self.cfg.actor_lr, self.actor.clone(), grads);
                self.actor_infer = None;
                actor_trained = true;
            }
        }
        if actor_trained {
            let (actor, critic, tau) = (&self.actor, &self.critic, self.cfg.tau);
            let (at, ct) = (self.actor_target.clone(), self.critic_target.clone());
            (self.actor_target, self.critic_target) =
                rayon::join(|| soft_update(at, actor, tau), || ct.soft_update(critic, tau));
        }
        self.updates += 1;
        Ok(stats)
    }

    /// Store networks, targets, optimizers and the update count (checkpoints).
    pub fn save(&self, w: &mut Writer) -> Result<()> {
        save_module(&self.actor, w, "td3.actor");
        save_module(&self.actor_target, w, "td3.actor_target");
        save_module(&self.critic, w, "td3.critic");
        save_module(&self.critic_target, w, "td3.critic_target");
        save_optimizer(&self.actor_opt, w, "td3.actor_opt")?;
        save_optimizer(&self.critic_opt, w, "td3.critic_opt")?;
        w.array("td3.updates", &[self.updates]);
        Ok(())
    }

    pub fn load(&mut self, r: &Reader) -> Result<()> {
        self.actor = load_module(self.actor.clone(), r, "td3.actor")?;
        self.actor_target = load_module(self.actor_target.clone(), r, "td3.actor_target")?;
        self.critic = load_module(self.critic.clone(), r, "td3.critic")?;
        self.critic_target = load_module(self.critic_target.clone(), r, "td3.critic_target")?;
        self.actor_opt = load_optimizer(self.actor_opt.clone(), r, "td3.actor_opt")?;
        self.critic_opt = load_optimizer(self.critic_opt.clone(), r, "td3.critic_opt")?;
        [self.updates] = r.fixed("td3.updates")?;
        self.actor_infer = None;
        Ok(())
    }

    /// Online critic, target critic and the TD target's policy as plain data, and the target noise
    /// of the next update's first batch.
    pub(crate) fn refresh_parts(&self) -> (TwinWeights, TwinWeights, ActorWeights, TargetNoise) {
        let (pn, nc) = (self.cfg.policy_noise as f32, self.cfg.noise_clip as f32);
        (
            self.critic.weights(),
            self.critic_target.weights(),
            self.actor_target.weights(&self.scale, pn, nc),
            TargetNoise::new(self.seed, self.updates, 0),
        )
    }

    /// The actor on the inner device (for export).
    pub(crate) fn inference_actor(&self) -> DetActor {
        self.actor.valid()
    }
    pub fn hidden(&self) -> Vec<usize> {
        self.cfg.hidden.clone()
    }
    pub fn scale(&self) -> &ActionScale {
        &self.scale
    }

    /// The online critics on the inner device.
    pub fn critic(&self) -> TwinCritic {
        self.critic.valid()
    }

    pub fn flat_params(&self) -> Vec<f32> {
        let mut v = flat_params(&self.actor);
        v.extend(flat_params(&self.actor_target));
        v.extend(flat_params(&self.critic));
        v.extend(flat_params(&self.critic_target));
        v
    }
}
