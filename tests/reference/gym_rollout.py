"""Reference rollouts with Gymnasium 1.4.0's v4 MuJoCo classes (the parity test's ground truth).

Usage: python gym_rollout.py MANIFEST.json
MANIFEST: a list of {"gym_id", "actions", "init_state", "friction", "damping", "out"} with an optional
"change": {"at", "friction", "damping"}; each case runs `gymnasium.make(gym_id)` (TimeLimit included),
scales every geom's sliding friction and every dof's damping, resets, sets the exact initial state (qpos
then qvel), steps the given actions until terminated or truncated, and writes
step,reward,terminated,truncated,obs_0.. with repr() floats. With "change", the model's friction and
damping are set to the defaults times the new scales just before action row "at" (from 0) is stepped.
"""
import csv
import json
import sys

import gymnasium as gym
import numpy as np


def read_rows(path):
    with open(path) as f:
        return [np.array([float(x) for x in row], dtype=np.float64) for row in csv.reader(f) if row]


def run(case):
    env = gym.make(case["gym_id"])
    model = env.unwrapped.model
    friction0, damping0 = model.geom_friction[:, 0].copy(), model.dof_damping.copy()
    model.geom_friction[:, 0] = friction0 * case["friction"]
    model.dof_damping[:] = damping0 * case["damping"]
    change = case.get("change")
    env.reset(seed=0)
    state = read_rows(case["init_state"])[0]
    nq = model.nq
    env.unwrapped.set_state(state[:nq], state[nq:])
    actions = read_rows(case["actions"])
    with open(case["out"], "w") as f:
        obs_dim = env.observation_space.shape[0]
        f.write("step,reward,terminated,truncated," + ",".join(f"obs_{i}" for i in range(obs_dim)) + "\n")
        for i, a in enumerate(actions):
            if change is not None and i == change["at"]:
                model.geom_friction[:, 0] = friction0 * change["friction"]
                model.dof_damping[:] = damping0 * change["damping"]
            obs, reward, terminated, truncated, _ = env.step(a)
            assert obs.dtype == np.float64 and obs.shape == (obs_dim,)
            f.write(f"{i},{float(reward)!r},{int(terminated)},{int(truncated)},")
            f.write(",".join(repr(float(x)) for x in obs) + "\n")
            if terminated or truncated:
                break
    env.close()


if __name__ == "__main__":
    for case in json.load(open(sys.argv[1])):
        run(case)
