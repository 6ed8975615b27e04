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

import argparse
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

LOG_STD_MAX = 2
LOG_STD_MIN = -5
ONE_BATCH = [s for s in dr.SAMPLERS if s != "la3p"]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env-id", default="InvertedDoublePendulum-v4")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--total-timesteps", type=int, default=60_000)
    p.add_argument("--learning-starts", type=int, default=5_000)
    p.add_argument("--buffer-size", type=int, default=1_000_000)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--tau", type=float, default=0.005)
    p.add_argument("--policy-lr", type=float, default=3e-4)
    p.add_argument("--q-lr", type=float, default=1e-3)
    p.add_argument("--policy-frequency", type=int, default=2)
    p.add_argument("--target-network-frequency", type=int, default=1)
    p.add_argument("--alpha", type=float, default=0.2, help="entropy coefficient (without --no-autotune: its start)")
    p.add_argument("--no-autotune", action="store_true")
    p.add_argument("--hidden", type=int, default=256)
    return parse_replay_args(p, argv)


def parse_replay_args(p, argv):
    """Add the arguments both examples share (the replay, the change, the detector) to ``p`` and
    parse ``argv`` with it."""
    p.add_argument("--replay", default="uniform", choices=ONE_BATCH)
    p.add_argument("--alpha-per", type=float, default=0.6, help="replay.per.alpha")
    p.add_argument("--beta-start", type=float, default=0.4, help="replay.per.beta_start")
    p.add_argument("--beta-end", type=float, default=1.0, help="replay.per.beta_end")
    p.add_argument("--is-normalisation", default="batch", choices=["batch", "mean"])
    p.add_argument("--change", default=None, help="KIND=SCALE, KIND damping or friction (none: stationary)")
    p.add_argument("--change-at", type=int, default=30_000)
    p.add_argument("--refresh-every", type=int, default=20_000, help="replay.deer.priority_refresh_every")
    p.add_argument("--detector", default="{}", help="ChangeDetector settings as JSON ([replay.deer.detector]'s keys)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--log-episodes", action="store_true")
    args = p.parse_args(argv)
    args.change = parse_change(p, args.change)
    try:
        args.detector = json.loads(args.detector)
    except json.JSONDecodeError as e:
        p.error(f"--detector: not JSON ({e})")
    return args


def parse_change(p, text):
    if text is None:
        return None
    kind, _, scale = text.partition("=")
    if kind not in ("damping", "friction"):
        p.error(f"--change: kind {kind!r} is not one of damping, friction (expected KIND=SCALE)")
    try:
        scale = float(scale)
    except ValueError:
        p.error(f"--change: scale {scale!r} is not a number (expected KIND=SCALE)")
    if not np.isfinite(scale) or scale < 0:
        p.error(f"--change: scale {scale} must be a finite number >= 0")
    return kind, scale


class PhysicsChange(gym.Wrapper):
    """Scales the model's dof damping or sliding friction (``change = (kind, scale)``) at the first
    reset at or after ``at`` env steps, and keeps each episode's {"step", "return", "length",
    "physics"}."""

    def __init__(self, env, change, at, log=False):
        super().__init__(env)
        self.change, self.at, self.log = change, at, log
        model = env.unwrapped.model
        self.damping, self.friction = model.dof_damping.copy(), model.geom_friction[:, 0].copy()
        self.changed, self.steps, self.episodes = False, 0, []
        self.ret, self.len = 0.0, 0

    def reset(self, **kwargs):
        if self.change is not None and not self.changed and self.steps >= self.at:
            kind, scale = self.change
            model = self.env.unwrapped.model
            if kind == "damping":
                model.dof_damping[:] = self.damping * scale
            else:
                model.geom_friction[:, 0] = self.friction * scale
            self.changed = True
        self.ret, self.len = 0.0, 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps, self.ret, self.len = self.steps + 1, self.ret + float(reward), self.len + 1
        if terminated or truncated:
            self.episodes.append({"step": self.steps, "return": self.ret, "length": self.len,
                                  "physics": "changed" if self.changed else "default"})
            if self.log:
                print(json.dumps(self.episodes[-1]), flush=True)
        return obs, reward, terminated, truncated, info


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


class DeerSide:
    """DEER's part of the loop: the detector on the reward stream, the critic ring, the snapshot
    taken at a change point, DoE for each batch and the whole-buffer refreshes. ``agent`` gives
    ``critic`` (a module), ``target(b)`` (the TD target) and ``critic_values(critic, obs, action)``
    (the twin critics' values)."""

    def __init__(self, agent, args):
        self.agent, self.args = agent, args
        self.detector = dr.ChangeDetector(seed=args.seed, **args.detector)
        cfg = self.detector.config
        self.ring = dr.CriticRing(window=cfg["window"], score_every=cfg["score_every"])
        self.snapshot = None
        self.boundary = None
        self.next_refresh = None
        self.declared = []

    def on_reward(self, reward, step):
        """One env step's reward (``step`` counts env steps, this one included); returns whether
        a change point was declared."""
        declared = False
        for _, _, change_at in self.detector.scores([reward]):
            if change_at is not None:
                self.boundary = change_at  # one reward per env step: the stream index is the step
                self.declared.append({"change_at": change_at, "declared_at": step})
                _, state = self.ring.at_or_before(change_at)
                self.snapshot = copy.deepcopy(self.agent.critic)
                self.snapshot.load_state_dict(state)
                self.next_refresh = step
                declared = True
        self.ring.record(len(self.detector), self.agent.critic.state_dict())
        return declared

    def doe(self, b, q_min):
        """Eq. 10: |min(Q1, Q2) - min(Q1s, Q2s)| at the batch's (s, a); 0 before a change point."""
        if self.snapshot is None:
            return np.zeros_like(q_min)
        with torch.no_grad():
            q_snap = torch.min(*self.agent.critic_values(self.snapshot, b["obs"], b["action"])).numpy()
        return np.abs(q_min - q_snap)

    def feedback(self, buf, batch, b, abs_td, q_min):
        buf.update_deer_priorities(batch["index"], abs_td, self.doe(b, q_min), self.boundary,
                                   self.detector.last_score)

    def refresh_if_due(self, buf, step):
        if self.next_refresh is None or step < self.next_refresh:
            return
        buf.refresh_deer_priorities(self.priorities_of, self.boundary, self.detector.last_score)
        self.next_refresh = step + self.args.refresh_every

    def priorities_of(self, batch):
        b = tensors(batch)
        target = self.agent.target(b)
        with torch.no_grad():
            q1, q2 = self.agent.critic_values(self.agent.critic, b["obs"], b["action"])
            abs_td = torch.maximum((q1 - target).abs(), (q2 - target).abs()).numpy()
            q_min = torch.min(q1, q2).numpy()
        return abs_td, self.doe(b, q_min)


def tensors(batch):
    return {k: torch.as_tensor(batch[k]) for k in ("obs", "action", "reward", "next_obs", "done")}


def make_buffer(env, args):
    per = {"alpha": args.alpha_per, "beta_start": args.beta_start, "beta_end": args.beta_end,
           "is_normalisation": args.is_normalisation}
    return dr.ReplayBuffer(args.buffer_size, env.observation_space.shape[0], env.action_space.shape[0],
                           sampler=args.replay, seed=args.seed,
                           per=per if args.replay == "per" or args.replay in dr.DEER_SAMPLERS else None)


def update(agent, deer, buf, step, args):
    batch = buf.sample(args.batch_size, progress=min(1.0, step / args.total_timesteps))
    b = tensors(batch)
    abs_td, q_min = agent.critic_step(b, torch.as_tensor(batch["weight"]))
    if deer is not None:
        deer.feedback(buf, batch, b, abs_td, q_min)
    elif args.replay == "per":
        buf.update_priorities(batch["index"], abs_td)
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


def summary(args, episodes, deer, wall):
    def mean(keep, among=episodes):
        r = [e["return"] for e in among if keep(e)]
        return float(np.mean(r)) if r else None

    return {
        "env_id": args.env_id, "replay": args.replay, "seed": args.seed, "steps": args.total_timesteps,
        "change": None if args.change is None else f"{args.change[0]}={args.change[1]}@{args.change_at}",
        "episodes": len(episodes),
        "mean_return_random_actions": mean(lambda e: e["step"] <= args.learning_starts),
        "mean_return_default": mean(lambda e: e["physics"] == "default"),
        "mean_return_changed": mean(lambda e: e["physics"] == "changed"),
        "mean_return_last_20": mean(lambda e: True, episodes[-20:]),
        "change_points": [] if deer is None else deer.declared, "wall_s": round(wall, 1),
    }


if __name__ == "__main__":
    print(json.dumps(train(parse_args())))
