"""CleanRL-style SAC and TD3 gradient steps in JAX, jitted with XLA on the CPU: the second reference
`deer bench update` is compared with, doing the work of `update.py` (same shapes, update schedule,
batch size and 100k-transition buffer, the batch drawn inside the compiled step).

Usage: python benches/reference/update_jax.py --algo sac|td3 [--obs 11 --act 3 --hidden 256
       --batch 256 --steps 300]
Prints one JSON object: grad_steps_per_s over `--steps` steps after a warm-up of 50 (which also
compiles). Install by hand (not a CI dependency): `python3 -m venv .deps/jax-venv &&
.deps/jax-venv/bin/pip install jax optax`.

As CleanRL's sac_continuous_action_jax.py and td3_continuous_action_jax.py write it: the networks as
parameter pytrees, optax's Adam (lr 1e-3), one `jax.jit` function per kind of step, so a step is one
compiled call with no Python inside it:
- SAC: every step the critics (twin Q [obs + act, 256, 256, 1], target from the target critics and
  the entropy-regularised next action) and the soft target update (tau 0.005); every second step
  the actor and the temperature twice (policy_frequency 2, automatic entropy tuning, target entropy
  -act), each actor step followed by its temperature step on the updated actor's log-probabilities.
- TD3: every step the critics (target policy smoothing: noise 0.2 clipped at 0.5); every second
  step the actor (on Q1) and the soft updates of the actor's and critics' targets.
The step's random draws (batch indices, the policy's noise) come from a JAX key that the compiled
step splits and returns, as CleanRL's jitted updates carry theirs.
"""
import json
import time

import jax
import jax.numpy as jnp
import optax
import shapes  # the shared arguments, beside this file

LOG_STD_MAX, LOG_STD_MIN = 2.0, -5.0


def dense(key, fan_in, fan_out):
    # torch.nn.Linear's default initialisation: U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for both
    kw, kb = jax.random.split(key)
    bound = 1.0 / jnp.sqrt(fan_in)
    return {"w": jax.random.uniform(kw, (fan_in, fan_out), minval=-bound, maxval=bound),
            "b": jax.random.uniform(kb, (fan_out,), minval=-bound, maxval=bound)}


def mlp(key, sizes):
    keys = jax.random.split(key, len(sizes) - 1)
    return [dense(k, a, b) for k, a, b in zip(keys, sizes[:-1], sizes[1:])]


def trunk(layers, x):
    for layer in layers:
        x = jax.nn.relu(x @ layer["w"] + layer["b"])
    return x


def q_value(p, s, a):
    x = trunk(p[:-1], jnp.concatenate([s, a], 1))
    return (x @ p[-1]["w"] + p[-1]["b"])[:, 0]


def sac_action(p, s, key):
    x = trunk(p["trunk"], s)
    mean = x @ p["mean"]["w"] + p["mean"]["b"]
    log_std = jnp.tanh(x @ p["log_std"]["w"] + p["log_std"]["b"])
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)
    std = jnp.exp(log_std)
    x_t = mean + std * jax.random.normal(key, mean.shape)
    y_t = jnp.tanh(x_t)
    log_prob = -0.5 * ((x_t - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi)
    log_prob = log_prob - jnp.log(1 - y_t ** 2 + 1e-6)
    return y_t, log_prob.sum(1)


def td3_action(p, s):
    x = trunk(p[:-1], s)
    return jnp.tanh(x @ p[-1]["w"] + p[-1]["b"])


def soft(target, online, tau):
    return jax.tree_util.tree_map(lambda t, o: tau * o + (1 - tau) * t, target, online)


def sample(buf, key, n, batch):
    idx = jax.random.randint(key, (batch,), 0, n)
    return {k: v[idx] for k, v in buf.items()}


def critic_loss(qs, b, y):
    return sum(((q_value(q, b["obs"], b["act"]) - y) ** 2).mean() for q in qs)


def jit_critic_only(critic_step):
    """The compiled step of the odd steps: the critic update alone (both algorithms)."""
    @jax.jit
    def step_critic(st, buf, key):
        key, kc = jax.random.split(key)
        st, _, loss = critic_step(st, buf, kc)
        return st, key, loss

    return step_critic


def make_sac(opt, n, batch, gamma, tau, act):
    target_entropy = -float(act)

    def critic_step(st, buf, key):
        kb, ka = jax.random.split(key)
        b = sample(buf, kb, n, batch)
        na, nlp = sac_action(st["actor"], b["nxt"], ka)
        qn = jnp.minimum(*(q_value(q, b["nxt"], na) for q in st["q_t"])) - jnp.exp(st["log_alpha"]) * nlp
        y = jax.lax.stop_gradient(b["rew"] + (1 - b["done"]) * gamma * qn)
        loss, g = jax.value_and_grad(critic_loss)(st["q"], b, y)
        upd, q_opt = opt.update(g, st["q_opt"], st["q"])
        q = optax.apply_updates(st["q"], upd)
        return {**st, "q": q, "q_opt": q_opt, "q_t": soft(st["q_t"], q, tau)}, b, loss

    def actor_and_alpha(st, b, key):
        key, k2 = jax.random.split(key)
        alpha = jnp.exp(st["log_alpha"])

        def actor_loss(p):
            pi, lp = sac_action(p, b["obs"], key)
            return (alpha * lp - jnp.minimum(*(q_value(q, b["obs"], pi) for q in st["q"]))).mean()

        g = jax.grad(actor_loss)(st["actor"])
        upd, a_opt = opt.update(g, st["a_opt"], st["actor"])
        actor = optax.apply_updates(st["actor"], upd)
        _, lp = sac_action(actor, b["obs"], k2)
        lp = jax.lax.stop_gradient(lp)
        g = jax.grad(lambda la: (-jnp.exp(la) * (lp + target_entropy)).mean())(st["log_alpha"])
        upd, al_opt = opt.update(g, st["al_opt"], st["log_alpha"])
        return {**st, "actor": actor, "a_opt": a_opt, "log_alpha": optax.apply_updates(st["log_alpha"], upd),
                "al_opt": al_opt}

    @jax.jit
    def step_all(st, buf, key):
        key, kc, k1, k2 = jax.random.split(key, 4)
        st, b, loss = critic_step(st, buf, kc)
        # CleanRL SAC: the actor (and alpha) step policy_frequency times, every policy_frequency steps
        st = actor_and_alpha(st, b, k1)
        return actor_and_alpha(st, b, k2), key, loss

    return jit_critic_only(critic_step), step_all


def make_td3(opt, n, batch, gamma, tau):
    def critic_step(st, buf, key):
        kb, kn = jax.random.split(key)
        b = sample(buf, kb, n, batch)
        noise = jnp.clip(jax.random.normal(kn, b["act"].shape) * 0.2, -0.5, 0.5)
        na = jnp.clip(td3_action(st["actor_t"], b["nxt"]) + noise, -1, 1)
        qn = jnp.minimum(*(q_value(q, b["nxt"], na) for q in st["q_t"]))
        y = jax.lax.stop_gradient(b["rew"] + (1 - b["done"]) * gamma * qn)
        loss, g = jax.value_and_grad(critic_loss)(st["q"], b, y)
        upd, q_opt = opt.update(g, st["q_opt"], st["q"])
        return {**st, "q": optax.apply_updates(st["q"], upd), "q_opt": q_opt}, b, loss

    @jax.jit
    def step_all(st, buf, key):
        key, kc = jax.random.split(key)
        st, b, loss = critic_step(st, buf, kc)
        g = jax.grad(lambda p: -q_value(st["q"][0], b["obs"], td3_action(p, b["obs"])).mean())(st["actor"])
        upd, a_opt = opt.update(g, st["a_opt"], st["actor"])
        actor = optax.apply_updates(st["actor"], upd)
        return {**st, "actor": actor, "a_opt": a_opt, "actor_t": soft(st["actor_t"], actor, tau),
                "q_t": soft(st["q_t"], st["q"], tau)}, key, loss

    return jit_critic_only(critic_step), step_all


def main():
    ap = shapes.parser()
    a = ap.parse_args()
    o, ac, h, B, gamma, tau, n = a.obs, a.act, a.hidden, a.batch, 0.99, 0.005, 100_000
    key = jax.random.PRNGKey(0)
    ks = jax.random.split(key, 10)
    buf = {"obs": jax.random.normal(ks[0], (n, o)), "act": jax.random.uniform(ks[1], (n, ac), minval=-1, maxval=1),
           "rew": jax.random.normal(ks[2], (n,)), "nxt": jax.random.normal(ks[3], (n, o)),
           "done": (jax.random.uniform(ks[4], (n,)) < 0.01).astype(jnp.float32)}
    opt = optax.adam(1e-3)
    q = [mlp(ks[5], [o + ac, h, h, 1]), mlp(ks[6], [o + ac, h, h, 1])]
    st = {"q": q, "q_t": q, "q_opt": opt.init(q)}
    if a.algo == "sac":
        t = mlp(ks[7], [o, h, h])
        actor = {"trunk": t, "mean": dense(ks[8], h, ac), "log_std": dense(ks[9], h, ac)}
        log_alpha = jnp.zeros(())
        st.update(actor=actor, a_opt=opt.init(actor), log_alpha=log_alpha, al_opt=opt.init(log_alpha))
        step_critic, step_all = make_sac(opt, n, B, gamma, tau, ac)
    else:
        actor = mlp(ks[7], [o, h, h, ac])
        st.update(actor=actor, actor_t=actor, a_opt=opt.init(actor))
        step_critic, step_all = make_td3(opt, n, B, gamma, tau)

    def run(st, key, steps):
        for k in range(steps):
            st, key, loss = (step_all if k % 2 == 0 else step_critic)(st, buf, key)
        jax.block_until_ready(loss)
        return st, key, float(loss)

    st, key, _ = run(st, key, 50)
    t0 = time.perf_counter()
    st, key, loss = run(st, key, a.steps)
    secs = time.perf_counter() - t0
    if not jnp.isfinite(loss):
        raise SystemExit(f"the critic loss is {loss}")
    print(json.dumps({"bench": "update-jax", "algo": a.algo, "obs": o, "act": ac, "hidden": h, "batch": B,
                      "steps": a.steps, "jax": jax.__version__, "backend": jax.default_backend(),
                      "grad_steps_per_s": a.steps / secs}))


if __name__ == "__main__":
    main()
