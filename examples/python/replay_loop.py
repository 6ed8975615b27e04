"""What the examples' training loops share and that needs no deep-learning framework: the replay and
change flags, the physics change (a Gymnasium wrapper), the buffer, DEER's side of the loop and
the summary. ``sac_torch.py`` (PyTorch, CleanRL-style), ``sac_sb3.py`` (Stable-Baselines3) and
``sac_jax.py`` (JAX with optax) stand on it; each gives ``DeerSide`` its critic hooks.
"""

import argparse
import json

import gymnasium as gym
import numpy as np

import deer_replay as dr

ONE_BATCH = [s for s in dr.SAMPLERS if s != "la3p"]


def parse_sac_args(description, argv=None, more=None):
    """CleanRL's ``sac_continuous_action.py`` flags with its defaults, then ``more(p)``'s, then the
    replay flags (``parse_replay_args``)."""
    p = argparse.ArgumentParser(description=description)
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
    p.add_argument("--alpha", type=float, default=0.2, help="entropy coefficient (without --no-autotune: its start)")
    p.add_argument("--no-autotune", action="store_true")
    p.add_argument("--hidden", type=int, default=256)
    if more is not None:
        more(p)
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


class DeerSide:
    """DEER's part of the loop: the detector on the reward stream, the critic ring, the snapshot
    taken at a change point, DoE for each batch and the whole-buffer refreshes. A framework's
    subclass gives the critic hooks: ``critic_state()`` (what the ring keeps of the live critic),
    ``copy_state`` (how the ring copies it), ``critic_from_state(state)`` (a critic to evaluate),
    ``as_batch(batch)`` (a sampled dict in the agent's form), ``twin_q(critic, b)`` (both critics'
    values at b's (s, a), numpy) and ``td_target(b)`` (the TD target, numpy)."""

    copy_state = None  # the ring's default: a deep copy

    def __init__(self, agent, args):
        self.agent, self.args = agent, args
        self.detector = dr.ChangeDetector(seed=args.seed, **args.detector)
        cfg = self.detector.config
        copy = {} if self.copy_state is None else {"copy": self.copy_state}
        self.ring = dr.CriticRing(window=cfg["window"], score_every=cfg["score_every"], **copy)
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
                self.snapshot = self.critic_from_state(state)
                self.next_refresh = step
                declared = True
        self.ring.record(len(self.detector), self.critic_state())
        return declared

    def doe(self, b, q_min):
        """Eq. 10: |min(Q1, Q2) - min(Q1s, Q2s)| at the batch's (s, a); 0 before a change point."""
        if self.snapshot is None:
            return np.zeros_like(q_min)
        return np.abs(q_min - np.minimum(*self.twin_q(self.snapshot, b)))

    def feedback(self, buf, batch, b, abs_td, q_min):
        buf.update_deer_priorities(batch["index"], abs_td, self.doe(b, q_min), self.boundary,
                                   self.detector.last_score)

    def refresh_if_due(self, buf, step):
        if self.next_refresh is None or step < self.next_refresh:
            return
        buf.refresh_deer_priorities(self.priorities_of, self.boundary, self.detector.last_score)
        self.next_refresh = step + self.args.refresh_every

    def priorities_of(self, batch):
        """|TD| (the larger of the twins') and DoE of held transitions, for a refresh."""
        b = self.as_batch(batch)
        target = self.td_target(b)
        q1, q2 = self.twin_q(self.agent.critic, b)
        return np.maximum(np.abs(q1 - target), np.abs(q2 - target)), self.doe(b, np.minimum(q1, q2))


def critic_update(agent, deer, buf, step, args, as_batch, as_weights):
    """Sample this update's batch, take the agent's critic step with its importance weights and
    feed |TD| (PER) or |TD| and DoE (DEER) back; returns the batch in the agent's form."""
    batch = buf.sample(args.batch_size, progress=min(1.0, step / args.total_timesteps))
    b = as_batch(batch)
    abs_td, q_min = agent.critic_step(b, as_weights(batch["weight"]))
    if deer is not None:
        deer.feedback(buf, batch, b, abs_td, q_min)
    elif args.replay == "per":
        buf.update_priorities(batch["index"], abs_td)
    return b


def make_buffer(env, args):
    per = {"alpha": args.alpha_per, "beta_start": args.beta_start, "beta_end": args.beta_end,
           "is_normalisation": args.is_normalisation}
    return dr.ReplayBuffer(args.buffer_size, env.observation_space.shape[0], env.action_space.shape[0],
                           sampler=args.replay, seed=args.seed,
                           per=per if args.replay == "per" or args.replay in dr.DEER_SAMPLERS else None)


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
