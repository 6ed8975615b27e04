"""The JAX example (sac_jax.py) where jax, optax and Gymnasium are installed: it learns on a short
run with each kind of replay, and DEER's side of the loop does what DEER needs at a change point
(the same checks as test_examples.py's for the PyTorch examples). Run by tests/python.rs with the
python named by DEER_JAX_PYTHON (or .deps/jax-venv's), which skips it, saying so, where jax is
missing."""

import pathlib
import sys
import unittest

import numpy as np
import jax
from jax.flatten_util import ravel_pytree

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import sac_jax as ex  # noqa: E402

SHORT = ["--total-timesteps", "2500", "--learning-starts", "500", "--hidden", "64", "--batch-size", "64",
         "--change", "damping=12", "--change-at", "1500"]


def flat(params):
    return np.asarray(ravel_pytree(params)[0])


class LearnsWithEachReplay(unittest.TestCase):
    def test_jax_example_learns_with_uniform_per_and_deer(self):
        for replay in ("uniform", "per", "deer"):
            with self.subTest(replay=replay):
                out = ex.train(ex.parse_args(SHORT + ["--replay", replay]))
                self.assertEqual(out["steps"], 2500)
                self.assertGreater(out["episodes"], 20)
                self.assertIsNotNone(out["mean_return_changed"], "the change was never applied")
                # random actions until step 500 keep the pendulum up a few steps; SAC learns past that
                self.assertGreater(out["mean_return_last_20"], 2 * out["mean_return_random_actions"], out)


class DeerSideAtAChangePoint(unittest.TestCase):
    """A planted jump in the reward stream: the detector declares it, the snapshot is the critic
    as it was at the change point (not the live one), the boundary is the change point, and the
    refresh due at the declaration sets every held transition's priority by Eqs. 15-16."""

    def test_declaration_snapshot_boundary_and_refresh(self):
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
            # the critic moves every step, as it would by training (a new pytree each time)
            agent.critic = jax.tree_util.tree_map(lambda p: p + 0.01, agent.critic)
        self.assertIsNotNone(declared_at, "no change point declared")
        b = deer.boundary
        self.assertLessEqual(abs(b - change), 100, deer.declared)
        k = max(t for t in critic_at if t <= b and t % 50 == 0)
        np.testing.assert_array_equal(flat(deer.snapshot), critic_at[k])
        self.assertFalse(np.array_equal(flat(deer.snapshot), flat(agent.critic)))
        deer.refresh_if_due(buf, declared_at)
        self.assertEqual(deer.next_refresh, declared_at + args.refresh_every)
        p = buf.probabilities()
        held = buf.get(buf.ids())
        abs_td, doe = deer.priorities_of(held)
        self.assertTrue(np.all(doe > 0))
        # Eqs. 15-16 with Eq. 17's alpha: the tree's probabilities from the refresh's |TD| and DoE
        w = min(1.0, max(0.0, deer.detector.last_score / np.log(2)))
        steps = np.arange(1, len(buf) + 1)

        def sig(x):
            with np.errstate(over="ignore"):  # exp(-x) of a large negative x: sig is 0, as it should be
                return 1 / (1 + np.exp(-np.asarray(x, dtype=np.float64)))

        eps = 1e-6
        pre = 2 * sig(-doe) + eps                                   # Eq. 15
        post = w * (2 * sig(doe) - 1) + (1 - w) * (2 * sig(abs_td) - 1) + eps   # Eq. 16
        prio = np.where(steps > b, post, pre) ** args.alpha_per
        np.testing.assert_allclose(p, prio / prio.sum(), rtol=1e-4)


if __name__ == "__main__":
    unittest.main()
