"""SAC in PyTorch, written as CleanRL's ``sac_continuous_action.py`` is (one file, its
hyper-parameters and networks), on a Gymnasium MuJoCo task whose physics changes during training,
with deer_replay's replay buffer: uniform, PER or DEER by one flag.

    python examples/python/sac_torch.py --replay deer --change damping=12 --change-at 30000

- ``--replay`` is any of ``deer_replay.SAMPLERS`` that gives one batch per update (all but LA3P).
- ``--change KIND=SCALE`` scales the model's dof damping or sliding friction (``damping`` or
  ``friction``) through ``env.unwrapped.model`` at the first episode boundary at or after
  ``--change-at`` (deer's ``apply = "episode"``: no episode mixes two physics).
- PER and DEER weight the critics' squared TD errors by Eq. 18's importance weights and feed |TD|
  back (the larger of the twin critics', as ``deer train``). DEER also watches the per-step reward
  stream with ``ChangeDetector``, keeps critic copies in a ``CriticRing``, and after a declared
  change point computes each batch's DoE (Eq. 10: the live critic's min(Q1, Q2) against the
  snapshot's) and refreshes every held transition's priority (at the declaration and every
  ``--refresh-every`` steps after, as ``replay.deer.priority_refresh_every``).
- ``--alpha-per 0.4 --beta-start 0.4 --beta-end 0.4`` is the setting deer's evidence study chose
  for DEER (``deer train --preset deer-study``); the defaults are PER's (0.6, 0.4 -> 1).

One thing ``deer train`` does that this loop leaves out: between refreshes it recomputes the
post-change leaves whenever the detector's score moves (Eq. 16 weighs DoE and |TD| by it); here a
transition's priority uses the score at its last update.

Prints one JSON line per episode ({"step", "return", "length", "physics"}) with ``--log-episodes``,
and a summary at the end: mean returns (under random actions, before and after the change, over
the last 20 episodes), the change points declared, the wall time.
"""

import copy
import json
import random
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torch.optim as optim

import deer_replay as dr
import replay_loop
from replay_loop import PhysicsChange, make_buffer, parse_sac_args, summary

LOG_STD_MAX = 2
LOG_STD_MIN = -5


def parse_args(argv=None):
    return parse_sac_args(__doc__.split("\n\n")[0], argv, lambda p: p.add_argument("--target-network-frequency", type=int, default=1))


class SoftQNetwork(nn.Module):
    def __init__(self, obs_dim, act_dim, hidden):
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + act_dim, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc3 = nn.Linear(hidden, 1)

    def forward(self, x, a):
        x = torch.cat([x, a], 1)
        return self.fc3(F.relu(self.fc2(F.relu(self.fc1(x)))))


class Actor(nn.Module):
    def __init__(self, env, hidden):
        super().__init__()
        obs_dim = int(np.prod(env.observation_space.shape))
        act_dim = int(np.prod(env.action_space.shape))
        self.fc1 = nn.Linear(obs_dim, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc_mean = nn.Linear(hidden, act_dim)
        self.fc_logstd = nn.Linear(hidden, act_dim)
        high, low = env.action_space.high, env.action_space.low
        self.register_buffer("action_scale", torch.tensor((high - low) / 2.0, dtype=torch.float32))
        self.register_buffer("action_bias", torch.tensor((high + low) / 2.0, dtype=torch.float32))

    def forward(self, x):
        x = F.relu(self.fc2(F.relu(self.fc1(x))))
        log_std = torch.tanh(self.fc_logstd(x))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)
        return self.fc_mean(x), log_std

    def get_action(self, x):
        mean, log_std = self(x)
        normal = torch.distributions.Normal(mean, log_std.exp())
        x_t = normal.rsample()
        y_t = torch.tanh(x_t)
        action = y_t * self.action_scale + self.action_bias
        log_prob = normal.log_prob(x_t) - torch.log(self.action_scale * (1 - y_t.pow(2)) + 1e-6)
        return action, log_prob.sum(1, keepdim=True), torch.tanh(mean) * self.action_scale + self.action_bias


class Sac:
    """The networks, their optimisers and one gradient step, CleanRL's, with importance weights."""

    def __init__(self, env, args):
        obs_dim = int(np.prod(env.observation_space.shape))
        act_dim = int(np.prod(env.action_space.shape))
        self.args = args
        self.actor = Actor(env, args.hidden)
        self.qf = nn.ModuleList([SoftQNetwork(obs_dim, act_dim, args.hidden) for _ in range(2)])
        self.qf_target = copy.deepcopy(self.qf)
        self.q_optimizer = optim.Adam(self.qf.parameters(), lr=args.q_lr)
        self.actor_optimizer = optim.Adam(self.actor.parameters(), lr=args.policy_lr)
        self.target_entropy = -float(act_dim)
        self.log_alpha = torch.tensor(np.log(args.alpha), dtype=torch.float32, requires_grad=True)
        self.a_optimizer = optim.Adam([self.log_alpha], lr=args.q_lr)
        self.alpha = args.alpha

    def target(self, b):
        """r + gamma (1 - d) (min(Q1', Q2')(s', a') - alpha log pi(a' | s')), a' ~ pi(s')."""
        with torch.no_grad():
            next_a, next_logp, _ = self.actor.get_action(b["next_obs"])
            q_next = torch.min(*(q(b["next_obs"], next_a) for q in self.qf_target)) - self.alpha * next_logp
            return b["reward"] + (1 - b["done"]) * self.args.gamma * q_next.view(-1)

    def critic_step(self, b, weight):
        """One critic step; returns |TD| (the larger of the twins') and min(Q1, Q2), both before it."""
        target = self.target(b)
        q1, q2 = (q(b["obs"], b["action"]).view(-1) for q in self.qf)
        loss = (weight * (q1 - target).pow(2)).mean() + (weight * (q2 - target).pow(2)).mean()
        self.q_optimizer.zero_grad()
        loss.backward()
        self.q_optimizer.step()
        with torch.no_grad():
            abs_td = torch.maximum((q1 - target).abs(), (q2 - target).abs())
            return abs_td.numpy(), torch.min(q1, q2).numpy()

    def actor_step(self, b):
        for _ in range(self.args.policy_frequency):  # CleanRL's delayed update, compensated
            pi, log_pi, _ = self.actor.get_action(b["obs"])
            q_pi = torch.min(*(q(b["obs"], pi) for q in self.qf))
            actor_loss = (self.alpha * log_pi - q_pi).mean()
            self.actor_optimizer.zero_grad()
            actor_loss.backward()
            self.actor_optimizer.step()
            if not self.args.no_autotune:
                with torch.no_grad():
                    _, log_pi, _ = self.actor.get_action(b["obs"])
                alpha_loss = (-self.log_alpha.exp() * (log_pi + self.target_entropy)).mean()
                self.a_optimizer.zero_grad()
                alpha_loss.backward()
                self.a_optimizer.step()
                self.alpha = self.log_alpha.exp().item()

    def polyak(self):
        with torch.no_grad():
            for p, tp in zip(self.qf.parameters(), self.qf_target.parameters()):
                tp.mul_(1 - self.args.tau).add_(self.args.tau * p)

    # what DeerSide asks of an agent: its critic (a module), its TD target, the twin values
    @property
    def critic(self):
        return self.qf

    def critic_values(self, critic, obs, action):
        return tuple(q(obs, action).view(-1) for q in critic)


class DeerSide(replay_loop.DeerSide):
    """DEER's side of the loop (replay_loop.DeerSide) for a PyTorch agent that gives ``critic`` (a
    module), ``target(b)`` (the TD target) and ``critic_values(critic, obs, action)`` (the twin
    critics' values): Sac here, DeerSAC in sac_sb3.py."""

    copy_state = staticmethod(copy.deepcopy)

    def critic_state(self):
        return self.agent.critic.state_dict()

    def critic_from_state(self, state):
        critic = copy.deepcopy(self.agent.critic)
        critic.load_state_dict(state)
        return critic

    def as_batch(self, batch):
        return tensors(batch)

    def twin_q(self, critic, b):
        with torch.no_grad():
            return tuple(q.numpy() for q in self.agent.critic_values(critic, b["obs"], b["action"]))

    def td_target(self, b):
        return self.agent.target(b).numpy()


def tensors(batch):
    return {k: torch.as_tensor(batch[k]) for k in ("obs", "action", "reward", "next_obs", "done")}


def update(agent, deer, buf, step, args):
    b = replay_loop.critic_update(agent, deer, buf, step, args, tensors, torch.as_tensor)
    if step % args.policy_frequency == 0:
        agent.actor_step(b)
    if step % args.target_network_frequency == 0:
        agent.polyak()


def train(args):
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    if args.threads:
        torch.set_num_threads(args.threads)
    env = PhysicsChange(gym.make(args.env_id), args.change, args.change_at, args.log_episodes)
    env.action_space.seed(args.seed)
    agent = Sac(env, args)
    buf = make_buffer(env, args)
    deer = DeerSide(agent, args) if args.replay in dr.DEER_SAMPLERS else None
    obs, _ = env.reset(seed=args.seed)
    start = time.time()
    for global_step in range(args.total_timesteps):
        step = global_step + 1
        if global_step < args.learning_starts:
            action = env.action_space.sample()
        else:
            with torch.no_grad():
                action, _, _ = agent.actor.get_action(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))
            action = action[0].numpy()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buf.add(obs, action, reward, next_obs, terminated, step=step)
        if deer is not None:
            deer.on_reward(float(reward), step)
        obs = env.reset()[0] if terminated or truncated else next_obs
        if global_step >= args.learning_starts:
            update(agent, deer, buf, global_step, args)
            if deer is not None:
                deer.refresh_if_due(buf, step)
    return summary(args, env.episodes, deer, time.time() - start)


if __name__ == "__main__":
    print(json.dumps(train(parse_args())))
