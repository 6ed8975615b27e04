"""Sample Gymnasium 1.4.0 v4 reset states: python gym_resets.py GYM_ID N OUT.csv (rows: qpos then qvel)."""
import sys
import warnings

import gymnasium as gym
import numpy as np

warnings.filterwarnings("ignore")
gym_id, n, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
env = gym.make(gym_id)
rows = []
for seed in range(n):
    env.reset(seed=seed)
    d = env.unwrapped.data
    rows.append(np.concatenate([d.qpos, d.qvel]))
np.savetxt(out, np.array(rows), delimiter=",", fmt="%.17g")
