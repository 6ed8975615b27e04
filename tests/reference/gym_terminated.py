"""Gymnasium 1.4.0's termination rule on given states: python gym_terminated.py CASES.json OUT.json.

CASES: a list of {"gym_id", "qpos", "qvel"} (values as strings, so "nan" and "inf" pass through JSON).
Each state is written into a fresh env's data as it is (no mj_forward, no stepping: the Ant and Hopper
rules read qpos and qvel only) and the env's own `terminated` property is read. OUT: a list of bools.
"""
import json
import sys
import warnings

import gymnasium as gym
import numpy as np

warnings.filterwarnings("ignore")
out = []
envs = {}
for case in json.load(open(sys.argv[1])):
    env = envs.setdefault(case["gym_id"], gym.make(case["gym_id"]))
    env.reset(seed=0)
    data = env.unwrapped.data
    data.qpos[:] = np.array([float(x) for x in case["qpos"]], dtype=np.float64)
    data.qvel[:] = np.array([float(x) for x in case["qvel"]], dtype=np.float64)
    out.append(bool(env.unwrapped.terminated))
json.dump(out, open(sys.argv[2], "w"))
