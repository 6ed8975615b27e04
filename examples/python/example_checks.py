"""The checks every example's tests make (test_examples.py for PyTorch and Stable-Baselines3,
test_example_jax.py for JAX), written once: it learns on a short run with each kind of replay, and
DEER's side of the loop does what DEER needs at a change point. Each test file gives the framework's
two hooks: ``flat(critic)``, the critic's parameters as one numpy array, and ``nudge(agent)``, which
moves the live critic as training would."""

import numpy as np

SHORT = ["--total-timesteps", "2500", "--learning-starts", "500", "--hidden", "64", "--batch-size", "64",
         "--change", "damping=12", "--change-at", "1500"]


def assert_learns(tc, example, extra=()):
    for replay in ("uniform", "per", "deer"):
        with tc.subTest(replay=replay):
            out = example.train(example.parse_args(SHORT + list(extra) + ["--replay", replay]))
            tc.assertEqual(out["steps"], 2500)
            tc.assertGreater(out["episodes"], 20)
            tc.assertIsNotNone(out["mean_return_changed"], "the change was never applied")
            # random actions until step 500 keep the pendulum up a few steps; SAC learns past that
            tc.assertGreater(out["mean_return_last_20"], 2 * out["mean_return_random_actions"], out)


def sig(x):
    with np.errstate(over="ignore"):  # exp(-x) of a large negative x: sig is 0, as it should be
        return 1 / (1 + np.exp(-np.asarray(x, dtype=np.float64)))


def assert_deer_side_at_a_change_point(tc, ex, flat, nudge):
    """A planted jump in the reward stream: the detector declares it, the snapshot is the critic
    as it was at the change point (not the live one), the boundary is the change point, and the
    refresh due at the declaration sets every held transition's priority by Eqs. 15-16."""
    args = ex.parse_args(["--replay", "deer", "--hidden", "16", "--detector",
                          '{"window": 200, "arm_after": 400, "score_every": 50}'])
    env = ex.gym.make(args.env_id)
    agent = ex.Sac(env, args)
    buf = ex.make_buffer(env, args)
    deer = ex.DeerSide(agent, args)
    rng = np.random.default_rng(0)
    critic_at, declared_at = {}, None
    change = 1000
    for step in range(1, 2001):
        obs = rng.normal(size=env.observation_space.shape[0])
        act = rng.uniform(-1, 1, size=env.action_space.shape[0])
        reward = rng.normal(0.0 if step <= change else 3.0)
        buf.add(obs, act, reward, obs, False, step=step)
        critic_at[step] = flat(agent.critic)  # the critic the ring sees after `step` rewards
        if deer.on_reward(reward, step):
            declared_at = step
            break
        nudge(agent)  # the critic moves every step, as it would by training
    tc.assertIsNotNone(declared_at, "no change point declared")
    b = deer.boundary
    tc.assertLessEqual(abs(b - change), 100, deer.declared)
    k = max(t for t in critic_at if t <= b and t % 50 == 0)
    np.testing.assert_array_equal(flat(deer.snapshot), critic_at[k])
    tc.assertFalse(np.array_equal(flat(deer.snapshot), flat(agent.critic)))
    deer.refresh_if_due(buf, declared_at)
    tc.assertEqual(deer.next_refresh, declared_at + args.refresh_every)
    p = buf.probabilities()
    held = buf.get(buf.ids())
    abs_td, doe = deer.priorities_of(held)
    tc.assertTrue(np.all(doe > 0))
    # Eqs. 15-16 with Eq. 17's alpha: the tree's probabilities from the refresh's |TD| and DoE
    w = min(1.0, max(0.0, deer.detector.last_score / np.log(2)))
    steps = np.arange(1, len(buf) + 1)
    eps = 1e-6
    pre = 2 * sig(-doe) + eps                                   # Eq. 15
    post = w * (2 * sig(doe) - 1) + (1 - w) * (2 * sig(abs_td) - 1) + eps   # Eq. 16
    prio = np.where(steps > b, post, pre) ** args.alpha_per
    np.testing.assert_allclose(p, prio / prio.sum(), rtol=1e-4)
