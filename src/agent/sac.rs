//! Soft Actor-Critic (Haarnoja et al.; CleanRL's `sac_continuous_action.py` update schedule):
//! twin critics with clipped double-Q targets, a tanh-squashed Gaussian actor, automatic entropy
//! tuning, delayed actor updates (policy_frequency updates every policy_frequency steps).

use anyhow::Result;
use burn::module::{Module, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;

use super::adam::FusedAdam;
use super::nets::{ActionScale, GaussianActor, TwinCritic};
use super::params::{flat_params, load_module, load_optimizer, save_module, save_optimizer};
use super::weights::{ActorWeights, TwinWeights};
use super::{AgentConfig, Tensors, UpdateStats, critic_step, in_halves, matrix, normal_noise, to_vec};
use crate::checkpoint::{Reader, Writer};
use crate::replay::{Batch, TrainBatch};
use crate::rng::{Rng, TargetNoise};

#[derive(Module, Debug)]
pub struct LogAlpha {
    pub value: Param<Tensor<1>>,
}

pub struct Sac {
    cfg: AgentConfig,
    device: Device,
    inner: Device,
    scale: ActionScale,
    actor: GaussianActor,
    critic: TwinCritic,
    /// On the inner device; never trained directly.
    critic_target: TwinCritic,
    log_alpha: LogAlpha,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    alpha_opt: ModuleOptimizer,
    target_entropy: f64,
    updates: u64,
    /// The run's seed: the TD target's noise is keyed by it (see `TargetNoise`).
    seed: u64,
    /// The actor on the inner device for rollouts, refreshed after each actor update.
    actor_infer: Option<GaussianActor>,
}

impl Sac {
    pub fn new(cfg: &AgentConfig, obs_dim: usize, scale: ActionScale, device: &Device, seed: u64) -> Sac {
        let device = device.clone().autodiff();
        let inner = device.clone().inner();
        let act_dim = scale.scale.len();
        let actor = GaussianActor::new(obs_dim, act_dim, &cfg.hidden, &device);
        let critic = TwinCritic::new(obs_dim, act_dim, &cfg.hidden, &device);
        let critic_target = critic.valid();
        let log_alpha = LogAlpha {
            value: Param::from_tensor(Tensor::from_floats([cfg.alpha.ln() as f32], &device)),
        };
        Sac {
            cfg: cfg.clone(),
            scale,
            actor,
            critic,
            critic_target,
            log_alpha,
            actor_opt: FusedAdam::module_optimizer(),
            critic_opt: FusedAdam::module_optimizer(),
            alpha_opt: FusedAdam::module_optimizer(),
            target_entropy: cfg.target_entropy.unwrap_or(-(act_dim as f64)),
            updates: 0,
            seed,
            actor_infer: None,
            device,
            inner,
        }
    }

    pub fn alpha(&self) -> f32 {
        if self.cfg.autotune {
            self.log_alpha.value.val().exp().into_scalar::<f32>()
        } else {
            self.cfg.alpha as f32
        }
    }

    fn infer_actor(&mut self) -> &GaussianActor {
        if self.actor_infer.is_none() {
            self.actor_infer = Some(self.actor.valid());
        }
        self.actor_infer.as_ref().unwrap()
    }

    pub fn act(&mut self, obs: &[f32], n: usize, explore: bool, rng: &mut Rng) -> Vec<f32> {
        let inner = self.inner.clone();
        let (scale, bias) = self.scale.tensors(&inner);
        let act_dim = self.scale.scale.len();
        let noise = explore.then(|| normal_noise(rng, n, act_dim, &inner));
        let actor = self.infer_actor();
        let obs = matrix(obs, n, &inner);
        let a = match noise {
            Some(noise) => actor.sample(obs, noise, &scale, &bias).0,
            None => actor.mean_action(obs, &scale, &bias),
        };
        to_vec(a)
    }

    /// The clipped double-Q soft target y = r + gamma (1 - d) (min Q'(s', a') - alpha log pi(a'|s')),
    /// computed on the inner device, with a' drawn with the target noise of this step for the
    /// batch's transition `ids` (so a priority refresh can repeat it).
    fn target(&mut self, b: &Batch, ids: &[u64], batch: u32) -> Tensor<2> {
        let inner = self.inner.clone();
        let n = b.reward.len();
        let t = Tensors::new(b, &vec![1.0; n], &inner);
        let (scale, bias) = self.scale.tensors(&inner);
        let ad = self.scale.scale.len();
        let z = TargetNoise::new(self.seed, self.updates, batch).normals(ids, ad);
        let noise = matrix(&z, n, &inner);
        let alpha = self.alpha() as f64;
        let gamma = self.cfg.gamma;
        let actor = self.infer_actor();
        let [next_a, next_logp] = in_halves([t.next_obs.clone(), noise], |[s, z]| {
            let (a, logp) = actor.sample(s, z, &scale, &bias);
            [a, logp]
        });
        let (q1, q2) = self.critic_target.forward(t.next_obs, next_a);
        let v = q1.min_pair(q2) - next_logp.mul_scalar(alpha);
        t.reward + t.not_done * v.mul_scalar(gamma)
    }

    pub fn update(&mut self, batches: &[TrainBatch], data: &[Batch], rng: &mut Rng) -> Result<UpdateStats> {
        let mut stats = UpdateStats {
            abs_td: vec![Vec::new(); batches.len()],
            q_min: vec![Vec::new(); batches.len()],
            ..UpdateStats::default()
        };
        let delayed = self.updates.is_multiple_of(self.cfg.policy_frequency as u64);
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
                for _ in 0..self.cfg.policy_frequency {
                    let (actor, alpha) = self.actor_step(b, n, rng);
                    (stats.actor_loss, stats.alpha_loss) = (Some(actor), alpha);
                }
            }
        }
        self.updates += 1;
        if self
            .updates
            .is_multiple_of(self.cfg.target_network_frequency as u64)
        {
            self.critic_target = self.critic_target.clone().soft_update(&self.critic, self.cfg.tau);
        }
        stats.alpha = self.alpha();
        Ok(stats)
    }

    /// actor loss mean(alpha log pi(a|s) - min Q(s, a)), then (autotune) the temperature loss
    /// mean(-exp(log_alpha) (log pi + target_entropy)) with log pi from the updated actor.
    fn actor_step(&mut self, b: &Batch, n: usize, rng: &mut Rng) -> (f32, Option<f32>) {
        let act_dim = self.scale.scale.len();
        let noise: Vec<f32> = (0..n * act_dim).map(|_| rng.normal() as f32).collect();
        let alpha = self.alpha() as f64;
        let od = b.obs.len() / n;
        // the critic's weights are constants here: no weight gradients, only the action's
        let critic = self.critic.clone().no_grad();
        let device = &self.device;
        let (value, grads) = super::grads_in_halves(&self.actor, device, n, |actor, rows| {
            let (scale, bias) = self.scale.tensors(device);
            let critic = critic.clone().fork(device);
            let obs = matrix(&b.obs[rows.start * od..rows.end * od], rows.len(), device);
            let z = matrix(
                &noise[rows.start * act_dim..rows.end * act_dim],
                rows.len(),
                device,
            );
            let (a, logp) = actor.sample(obs.clone(), z, &scale, &bias);
            let (q1, q2) = critic.forward(obs, a);
            (logp.mul_scalar(alpha) - q1.min_pair(q2))
                .sum()
                .div_scalar(n as f64)
        });
        self.actor = self.actor_opt.step(self.cfg.actor_lr, self.actor.clone(), grads);
        self.actor_infer = None;
        let mut alpha_value = None;
        if self.cfg.autotune {
            let inner = self.inner.clone();
            let (s, bb) = self.scale.tensors(&inner);
            let noise = normal_noise(rng, n, act_dim, &inner);
            let obs = matrix(&b.obs, n, &inner);
            let actor = self.infer_actor();
            let [logp] = in_halves([obs, noise], |[o, z]| [actor.sample(o, z, &s, &bb).1]);
            let logp = logp.add_scalar(self.target_entropy).autodiff();
            let alpha_loss = (self.log_alpha.value.val().exp().reshape([1, 1]).neg() * logp).mean();
            alpha_value = Some(alpha_loss.clone().detach().into_scalar::<f32>());
            let grads = GradientsParams::from_grads(alpha_loss.backward(), &self.log_alpha);
            self.log_alpha = self
                .alpha_opt
                .step(self.cfg.alpha_lr, self.log_alpha.clone(), grads);
        }
        (value, alpha_value)
    }

    /// Store networks, target, temperature, optimizers and the update count (checkpoints).
    pub fn save(&self, w: &mut Writer) -> Result<()> {
        save_module(&self.actor, w, "sac.actor");
        save_module(&self.critic, w, "sac.critic");
        save_module(&self.critic_target, w, "sac.critic_target");
        save_module(&self.log_alpha, w, "sac.log_alpha");
        save_optimizer(&self.actor_opt, w, "sac.actor_opt")?;
        save_optimizer(&self.critic_opt, w, "sac.critic_opt")?;
        save_optimizer(&self.alpha_opt, w, "sac.alpha_opt")?;
        w.array("sac.updates", &[self.updates]);
        Ok(())
    }

    pub fn load(&mut self, r: &Reader) -> Result<()> {
        self.actor = load_module(self.actor.clone(), r, "sac.actor")?;
        self.critic = load_module(self.critic.clone(), r, "sac.critic")?;
        self.critic_target = load_module(self.critic_target.clone(), r, "sac.critic_target")?;
        self.log_alpha = load_module(self.log_alpha.clone(), r, "sac.log_alpha")?;
        self.actor_opt = load_optimizer(self.actor_opt.clone(), r, "sac.actor_opt")?;
        self.critic_opt = load_optimizer(self.critic_opt.clone(), r, "sac.critic_opt")?;
        self.alpha_opt = load_optimizer(self.alpha_opt.clone(), r, "sac.alpha_opt")?;
        [self.updates] = r.fixed("sac.updates")?;
        self.actor_infer = None;
        Ok(())
    }

    /// Online critic, target critic and the TD target's policy as plain data, and the target noise
    /// of the next update's first batch.
    pub(crate) fn refresh_parts(&self) -> (TwinWeights, TwinWeights, ActorWeights, TargetNoise) {
        (
            self.critic.weights(),
            self.critic_target.weights(),
            self.actor.weights(&self.scale, self.alpha()),
            TargetNoise::new(self.seed, self.updates, 0),
        )
    }

    /// The actor on the inner device (for export).
    pub(crate) fn inference_actor(&self) -> GaussianActor {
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
        v.extend(flat_params(&self.critic));
        v.extend(flat_params(&self.critic_target));
        v.extend(flat_params(&self.log_alpha));
        v
    }
}
