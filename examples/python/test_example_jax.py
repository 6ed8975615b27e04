"""The JAX example (sac_jax.py) where jax, optax and Gymnasium are installed: it learns on a short
run with each kind of replay, and DEER's side of the loop does what DEER needs at a change point
(example_checks.py, the checks the PyTorch examples' tests make). Run by tests/python.rs with the
python named by DEER_JAX_PYTHON (or .deps/jax-venv's), which skips it, saying so, where jax is
missing."""

import pathlib
import sys
import unittest

import jax
import numpy as np
from jax.flatten_util import ravel_pytree

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import example_checks as checks  # noqa: E402
import sac_jax as ex  # noqa: E402


def flat(params):
    return np.asarray(ravel_pytree(params)[0])


def nudge(agent):  # a new pytree each step: JAX's parameters are immutable
    agent.critic = jax.tree_util.tree_map(lambda p: p + 0.01, agent.critic)


class LearnsWithEachReplay(unittest.TestCase):
    def test_jax_example_learns_with_uniform_per_and_deer(self):
        checks.assert_learns(self, ex)


class DeerSideAtAChangePoint(unittest.TestCase):
    def test_declaration_snapshot_boundary_and_refresh(self):
        checks.assert_deer_side_at_a_change_point(self, ex, flat, nudge)


if __name__ == "__main__":
    unittest.main()
