"""Run an exported deer policy with numpy only: python policy_numpy.py POLICY.safetensors OBS.csv
Prints one row of actions per observation row (float64 arithmetic on the stored float32 weights).

This is the ten-line recipe of the README: the metadata says which layers there are and how the
action is scaled; weights are [fan_in, fan_out] (x @ W + b).
"""
import json
import sys

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

path, obs_path = sys.argv[1], sys.argv[2]
meta = safe_open(path, "np").metadata()
w = {k: v.astype(np.float64) for k, v in load_file(path).items()}
scale, bias = np.array(json.loads(meta["action_scale"])), np.array(json.loads(meta["action_bias"]))
trunk = "trunk" if meta["algo"] == "sac" else "net"
n = len([k for k in w if k.startswith(trunk + ".layers.") and k.endswith(".weight")])
x = np.loadtxt(obs_path, delimiter=",", ndmin=2)
for i in range(n):
    x = x @ w[f"{trunk}.layers.{i}.weight"] + w[f"{trunk}.layers.{i}.bias"]
    if meta["algo"] == "sac" or i < n - 1:
        x = np.maximum(x, 0.0)  # SAC's trunk ends in a ReLU before the mean head
if meta["algo"] == "sac":
    x = x @ w["mean.weight"] + w["mean.bias"]
a = np.tanh(x) * scale + bias
np.savetxt(sys.stdout, a, delimiter=",", fmt="%.17g")
