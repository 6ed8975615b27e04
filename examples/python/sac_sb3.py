"""Stable-Baselines3's SAC with deer_replay's replay (uniform, PER or DEER by one flag), without a
fork of SB3: a ``ReplayBuffer`` subclass over ``deer_replay.ReplayBuffer`` and a SAC subclass
whose ``train`` is SB3's with Eq. 18's importance weights on the critic loss and the priority
feedback after each critic step (what SB3's prioritised-replay pull request 1622 does for DQN).

    python examples/python/sac_sb3.py --replay deer --change damping=12 --change-at 30000

Hyper-parameters are SB3's SAC defaults (learning rate 3e-4, batch 256, tau 0.005, learning from
step 100, entropy coefficient tuned); the flags shared with ``sac_torch.py`` (replay, PER's
settings, the change, the detector) mean the same. One env (DEER's reward stream is one stream).
"""

import argparse
import json
import time

import gymnasium as gym
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update

import deer_replay as dr
from replay_loop import PhysicsChange, parse_replay_args, summary
from sac_torch import DeerSide


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env-id", default="InvertedDoublePendulum-v4")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--total-timesteps", type=int, default=60_000)
    p.add_argument("--learning-starts", type=int, default=100)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--hidden", type=int, default=256)
    return parse_replay_args(p, argv)


class DeerReplayBuffer(ReplayBuffer):
    """SB3's replay-buffer interface over ``deer_replay.ReplayBuffer`` (one env). It holds no
    arrays of its own; ``sample`` keeps the batch's ids and weights for ``DeerSAC.train``."""

    def __init__(self, buffer_size, observation_space, action_space, device="auto", n_envs=1,
                 optimize_memory_usage=False, handle_timeout_termination=True, sampler="uniform",
                 seed=0, per=None):
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs=n_envs)
        if n_envs != 1:
            raise ValueError(f"n_envs: DeerReplayBuffer takes one env, got {n_envs}")
        if optimize_memory_usage:
            raise ValueError("optimize_memory_usage: not supported by DeerReplayBuffer (it stores next_obs)")
        self.handle_timeout_termination = handle_timeout_termination
        self.inner = dr.ReplayBuffer(buffer_size, self.obs_shape[0], self.action_dim, sampler=sampler,
                                     seed=seed, per=per)
        self.deer = None  # DEER's side, set by DeerSAC for a DEER sampler
        self.batch = None
        self.progress = 0.0
        self.steps = 0

    def add(self, obs, next_obs, action, reward, done, infos):
        truncated = self.handle_timeout_termination and infos[0].get("TimeLimit.truncated", False)
        self.steps += 1
        self.inner.add(obs[0], action[0], reward[0], next_obs[0], bool(done[0]) and not truncated,
                       step=self.steps)
        if self.deer is not None:
            self.deer.on_reward(float(reward[0]), self.steps)

    def size(self):
        return len(self.inner)

    def sample(self, batch_size, env=None):
        self.batch = b = self.inner.sample(batch_size, progress=self.progress)
        data = (self._normalize_obs(b["obs"], env), b["action"], self._normalize_obs(b["next_obs"], env),
                b["done"].reshape(-1, 1), self._normalize_reward(b["reward"].reshape(-1, 1), env))
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))

    def feedback(self, abs_td, q_min, data):
        """|TD| (and for DEER, DoE) of the batch ``sample`` gave last, back to the sampler."""
        if self.deer is not None:
            b = {"obs": data.observations, "action": data.actions}
            self.deer.feedback(self.inner, self.batch, b, abs_td, q_min)
        elif self.inner.sampler == "per":
            self.inner.update_priorities(self.batch["index"], abs_td)


class DeerSAC(SAC):
    """SB3's SAC whose critic loss carries the importance weights of the batch and whose critic
    step feeds |TD| back; for a DEER sampler, DEER's side of the loop (``sac_torch.DeerSide``)."""

    def __init__(self, *args, deer_args=None, **kwargs):
        self.deer_args = deer_args
        super().__init__(*args, **kwargs)

    def _setup_model(self):
        super()._setup_model()
        if self.replay_buffer.inner.sampler in dr.DEER_SAMPLERS:
            self.replay_buffer.deer = DeerSide(self, self.deer_args)

    # what DeerSide asks of an agent: its critic (a module), its TD target, the twin values
    def critic_values(self, critic, obs, action):
        return tuple(q.view(-1) for q in critic(obs, action))

    def target(self, b, ent_coef=None):
        if ent_coef is None:
            tuned = self.ent_coef_optimizer is not None
            ent_coef = th.exp(self.log_ent_coef.detach()) if tuned else self.ent_coef_tensor
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(b["next_obs"])
            next_q = th.min(th.cat(self.critic_target(b["next_obs"], next_actions), dim=1), dim=1, keepdim=True)[0]
            next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
            return (b["reward"].reshape(-1, 1) + (1 - b["done"].reshape(-1, 1)) * self.gamma * next_q).view(-1)

    def train(self, gradient_steps, batch_size=64):
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)
        rb = self.replay_buffer
        rb.progress = min(1.0, self.num_timesteps / max(1, self._total_timesteps))
        for gradient_step in range(gradient_steps):
            data = rb.sample(batch_size, env=self._vec_normalize_env)
            weight = th.as_tensor(rb.batch["weight"]).reshape(-1, 1)
            actions_pi, log_prob = self.actor.action_log_prob(data.observations)
            log_prob = log_prob.reshape(-1, 1)
            if self.ent_coef_optimizer is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())
                ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
                self.ent_coef_optimizer.zero_grad()
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()
            else:
                ent_coef = self.ent_coef_tensor
            b = {"obs": data.observations, "next_obs": data.next_observations, "reward": data.rewards,
                 "done": data.dones}
            target = self.target(b, ent_coef).reshape(-1, 1)
            current_q = self.critic(data.observations, data.actions)
            # SB3's 0.5 * sum of the critics' MSE, each squared error weighted by Eq. 18
            critic_loss = 0.5 * sum((weight * (q - target).pow(2)).mean() for q in current_q)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()
            with th.no_grad():
                abs_td = th.max(th.cat([(q - target).abs() for q in current_q], dim=1), dim=1)[0].numpy()
                q_min = th.min(th.cat(current_q, dim=1), dim=1)[0].numpy()
            rb.feedback(abs_td, q_min, data)
            q_pi = th.cat(self.critic(data.observations, actions_pi), dim=1)
            actor_loss = (ent_coef * log_prob - th.min(q_pi, dim=1, keepdim=True)[0]).mean()
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()
            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        self._n_updates += gradient_steps
        if rb.deer is not None:
            rb.deer.refresh_if_due(rb.inner, self.num_timesteps)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/critic_loss", critic_loss.item())


def train(args):
    if args.threads:
        th.set_num_threads(args.threads)
    env = PhysicsChange(gym.make(args.env_id), args.change, args.change_at, args.log_episodes)
    per = {"alpha": args.alpha_per, "beta_start": args.beta_start, "beta_end": args.beta_end,
           "is_normalisation": args.is_normalisation}
    keeps_priorities = args.replay == "per" or args.replay in dr.DEER_SAMPLERS
    model = DeerSAC(
        "MlpPolicy", env, seed=args.seed, batch_size=args.batch_size, learning_starts=args.learning_starts,
        policy_kwargs={"net_arch": [args.hidden, args.hidden]}, replay_buffer_class=DeerReplayBuffer,
        replay_buffer_kwargs={"sampler": args.replay, "seed": args.seed, "per": per if keeps_priorities else None},
        deer_args=args, verbose=0)
    start = time.time()
    model.learn(total_timesteps=args.total_timesteps)
    return summary(args, env.episodes, model.replay_buffer.deer, time.time() - start)


if __name__ == "__main__":
    print(json.dumps(train(parse_args())))
