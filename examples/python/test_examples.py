"""The examples (sac_torch.py, sac_sb3.py) where torch, Stable-Baselines3 and Gymnasium are
installed: each learns on a short run with each kind of replay, and DEER's side of the loop does
what DEER needs at a change point (example_checks.py). Run by tests/python.rs with the python named
by DEER_TORCH_PYTHON (or .deps/venv's), which skips them, saying so, where torch is missing."""

import pathlib
import sys
import unittest

import torch

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # sac_sb3 imports sac_torch, as it does when run from its folder
import example_checks as checks  # noqa: E402
import sac_sb3  # noqa: E402
import sac_torch as ex  # noqa: E402

ONE_THREAD = ["--threads", "1"]


def flat(module):
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()]).numpy().copy()


def nudge(agent):
    with torch.no_grad():
        for p in agent.critic.parameters():
            p.add_(0.01)


class LearnsWithEachReplay(unittest.TestCase):
    def test_torch_example_learns_with_uniform_per_and_deer(self):
        checks.assert_learns(self, ex, ONE_THREAD)

    def test_sb3_example_learns_with_uniform_per_and_deer(self):
        checks.assert_learns(self, sac_sb3, ONE_THREAD)


class DeerSideAtAChangePoint(unittest.TestCase):
    def test_declaration_snapshot_boundary_and_refresh(self):
        checks.assert_deer_side_at_a_change_point(self, ex, flat, nudge)


if __name__ == "__main__":
    unittest.main()
