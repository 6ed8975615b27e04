"""SAC in JAX (jit-compiled updates, optax's Adam), written as CleanRL's JAX scripts are (one file,
plain functions over parameter pytrees), on a Gymnasium MuJoCo task whose physics changes during
training, with deer_replay's replay buffer: uniform, PER or DEER by one flag.

    python examples/python/sac_jax.py --replay deer --change damping=12 --change-at 30000

The flags, the physics change and DEER's side of the loop are ``sac_torch.py``'s (from
``replay_loop.py``); the networks and hyper-parameters are CleanRL's ``sac_continuous_action.py``
(two critics of two hidden layers, a tanh-squashed Gaussian actor, the entropy coefficient tuned,
the actor updated every second step and compensated). PER and DEER weight the critics' squared TD
errors by Eq. 18's importance weights and feed |TD| back (the larger of the twins'); DEER's DoE
(Eq. 10) compares the live critics with the snapshot taken at the change point. Parameter pytrees
are immutable, so the critic ring keeps them as they are (``copy=lambda p: p``).

Prints one JSON line per episode with ``--log-episodes``, and the same summary as sac_torch.py.
"""

import json
import time
from functools import partial

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import optax

import replay_loop
from replay_loop import PhysicsChange, make_buffer, parse_sac_args, summary

import deer_replay as dr

LOG_STD_MAX = 2
LOG_STD_MIN = -5


def parse_args(argv=None):
    return parse_sac_args(__doc__.split("\n\n")[0], argv)


def linear(key, n_in, n_out):
    """PyTorch's nn.Linear initialisation: weights and bias uniform in +-1/sqrt(n_in)."""
    kw, kb = jax.random.split(key)
    bound = 1.0 / np.sqrt(n_in)
    return {"w": jax.random.uniform(kw, (n_in, n_out), minval=-bound, maxval=bound),
            "b": jax.random.uniform(kb, (n_out,), minval=-bound, maxval=bound)}


def mlp_init(key, sizes):
    return [linear(k, a, b) for k, a, b in zip(jax.random.split(key, len(sizes) - 1), sizes[:-1], sizes[1:])]


def mlp(layers, x):
    for layer in layers[:-1]:
        x = jax.nn.relu(x @ layer["w"] + layer["b"])
    return x @ layers[-1]["w"] + layers[-1]["b"]


def twin_q(critic, obs, action):
    """Both critics' Q(s, a), each of shape (batch,)."""
    x = jnp.concatenate([obs, action], axis=1)
    return mlp(critic[0], x)[:, 0], mlp(critic[1], x)[:, 0]


def policy(actor, obs, key, scale, bias):
    """A tanh-squashed Gaussian action, its log-probability (with the squashing's correction) and
    the deterministic action, as CleanRL's Actor.get_action."""
    out = mlp(actor, obs)
    mean, log_std = jnp.split(out, 2, axis=-1)
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(log_std) + 1)
    std = jnp.exp(log_std)
    x = mean + std * jax.random.normal(key, mean.shape)
    y = jnp.tanh(x)
    log_prob = -0.5 * ((x - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi)
    log_prob = log_prob - jnp.log(scale * (1 - y ** 2) + 1e-6)
    return y * scale + bias, log_prob.sum(-1), jnp.tanh(mean) * scale + bias


class Sac:
    """The parameters, their optimisers and the jit-compiled steps; ``critic`` is the live twin
    critics' pytree (what DeerSide reads)."""

    def __init__(self, env, args):
        obs_dim = int(np.prod(env.observation_space.shape))
        act_dim = int(np.prod(env.action_space.shape))
        self.args = args
        high, low = env.action_space.high, env.action_space.low
        self.scale = jnp.asarray((high - low) / 2.0, dtype=jnp.float32)
        self.bias = jnp.asarray((high + low) / 2.0, dtype=jnp.float32)
        key = jax.random.PRNGKey(args.seed)
        self.key, ka, k1, k2 = jax.random.split(key, 4)
        h = args.hidden
        self.actor = mlp_init(ka, [obs_dim, h, h, 2 * act_dim])
        self.critic = [mlp_init(k, [obs_dim + act_dim, h, h, 1]) for k in (k1, k2)]
        self.critic_target = self.critic
        self.log_alpha = jnp.asarray(np.log(args.alpha), dtype=jnp.float32)
        self.q_opt, self.pi_opt, self.a_opt = (optax.adam(lr) for lr in (args.q_lr, args.policy_lr, args.q_lr))
        self.q_state = self.q_opt.init(self.critic)
        self.pi_state = self.pi_opt.init(self.actor)
        self.a_state = self.a_opt.init(self.log_alpha)
        self.target_entropy = -float(act_dim)

    def next_key(self):
        self.key, k = jax.random.split(self.key)
        return k

    @property
    def alpha(self):
        return jnp.exp(self.log_alpha)

    def act(self, obs):
        a, _, _ = _policy_jit(self.actor, jnp.asarray(obs, jnp.float32)[None], self.next_key(), self.scale, self.bias)
        return np.asarray(a[0])

    def target(self, b):
        """r + gamma (1 - d) (min(Q1', Q2')(s', a') - alpha log pi(a' | s')), a' ~ pi(s')."""
        return _td_target(self.actor, self.critic_target, b, self.next_key(), self.alpha, self.scale, self.bias,
                          self.args.gamma)

    def critic_step(self, b, weight):
        """One critic step; returns |TD| (the larger of the twins') and min(Q1, Q2), both before it."""
        target = self.target(b)
        self.critic, self.q_state, abs_td, q_min = _critic_step(self.q_opt, self.critic, self.q_state, b,
                                                                target, weight)
        return np.asarray(abs_td), np.asarray(q_min)

    def actor_step(self, b):
        for _ in range(self.args.policy_frequency):  # CleanRL's delayed update, compensated
            self.actor, self.pi_state = _actor_step(self.pi_opt, self.actor, self.pi_state, self.critic, b["obs"],
                                                    self.next_key(), self.alpha, self.scale, self.bias)
            if not self.args.no_autotune:
                self.log_alpha, self.a_state = _alpha_step(self.a_opt, self.log_alpha, self.a_state, self.actor,
                                                           b["obs"], self.next_key(), self.target_entropy,
                                                           self.scale, self.bias)

    def polyak(self):
        self.critic_target = _polyak(self.critic, self.critic_target, self.args.tau)


_policy_jit = jax.jit(policy)
_twin_q_jit = jax.jit(twin_q)


@partial(jax.jit, static_argnames=("gamma",))
def _td_target(actor, critic_target, b, key, alpha, scale, bias, gamma):
    next_a, next_logp, _ = policy(actor, b["next_obs"], key, scale, bias)
    q_next = jnp.minimum(*twin_q(critic_target, b["next_obs"], next_a)) - alpha * next_logp
    return b["reward"] + (1 - b["done"]) * gamma * q_next


@partial(jax.jit, static_argnames=("opt",))
def _critic_step(opt, critic, opt_state, b, target, weight):
    def loss(c):
        q1, q2 = twin_q(c, b["obs"], b["action"])
        return (weight * (q1 - target) ** 2).mean() + (weight * (q2 - target) ** 2).mean(), (q1, q2)

    (_, (q1, q2)), grads = jax.value_and_grad(loss, has_aux=True)(critic)
    updates, opt_state = opt.update(grads, opt_state)
    abs_td = jnp.maximum(jnp.abs(q1 - target), jnp.abs(q2 - target))
    return optax.apply_updates(critic, updates), opt_state, abs_td, jnp.minimum(q1, q2)


@partial(jax.jit, static_argnames=("opt",))
def _actor_step(opt, actor, opt_state, critic, obs, key, alpha, scale, bias):
    def loss(a):
        pi, log_pi, _ = policy(a, obs, key, scale, bias)
        return (alpha * log_pi - jnp.minimum(*twin_q(critic, obs, pi))).mean()

    grads = jax.grad(loss)(actor)
    updates, opt_state = opt.update(grads, opt_state)
    return optax.apply_updates(actor, updates), opt_state


@partial(jax.jit, static_argnames=("opt", "target_entropy"))
def _alpha_step(opt, log_alpha, opt_state, actor, obs, key, target_entropy, scale, bias):
    _, log_pi, _ = policy(actor, obs, key, scale, bias)
    log_pi = jax.lax.stop_gradient(log_pi)
    grad = jax.grad(lambda la: (-jnp.exp(la) * (log_pi + target_entropy)).mean())(log_alpha)
    updates, opt_state = opt.update(grad, opt_state)
    return optax.apply_updates(log_alpha, updates), opt_state


@jax.jit
def _polyak(critic, target, tau):
    return jax.tree_util.tree_map(lambda p, t: tau * p + (1 - tau) * t, critic, target)


class DeerSide(replay_loop.DeerSide):
    """DEER's side of the loop (replay_loop.DeerSide) for the JAX agent: the ring keeps the critic
    pytree itself (immutable: no copy), and the snapshot is that pytree."""

    copy_state = staticmethod(lambda p: p)

    def critic_state(self):
        return self.agent.critic

    def critic_from_state(self, state):
        return state

    def as_batch(self, batch):
        return arrays(batch)

    def twin_q(self, critic, b):
        return tuple(np.asarray(q) for q in _twin_q_jit(critic, b["obs"], b["action"]))

    def td_target(self, b):
        return np.asarray(self.agent.target(b))


def arrays(batch):
    return {k: jnp.asarray(batch[k]) for k in ("obs", "action", "reward", "next_obs", "done")}


def update(agent, deer, buf, step, args):
    b = replay_loop.critic_update(agent, deer, buf, step, args, arrays, jnp.asarray)
    if step % args.policy_frequency == 0:
        agent.actor_step(b)
    agent.polyak()


def train(args):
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
            action = agent.act(obs)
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
