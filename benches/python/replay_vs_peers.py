"""deer_replay against the replay packages a Python user would pick instead, in one process, at 1M
transitions of Hopper's widths (obs 11, action 3), float32 throughout:

- rlox (a Rust/PyO3 RL package: ``ReplayBuffer``, ``PrioritizedReplayBuffer``),
- cpprb 11 (C++/Cython: ``ReplayBuffer``, ``PrioritizedReplayBuffer``),
- TorchRL (C++ segment trees: ``TensorDictReplayBuffer``, ``TensorDictPrioritizedReplayBuffer``
  over a ``LazyTensorStorage``, torch on one thread),
- a plain numpy buffer (preallocated arrays, fancy indexing).

    python benches/python/replay_vs_peers.py [--rounds 5] [--iters 2000] [--capacity 1000000]

A package that is not installed is left out, saying so. Operations, each the mean over ``--iters``
calls; in each round every package runs each operation before the next round starts
(interleaved), and the summary gives medians over rounds:

- ``per``: sample 256 (alpha 0.6, beta 0.4) and update the 256 priorities, per update;
- ``uniform``: sample 256 from a uniform buffer;
- ``add``: a batch of 16 transitions (a 16-copy vector env's step) into a full uniform buffer (the
  ring wraps);
- ``add_per``: the same into a full prioritised buffer (rlox's has no batch insert: 16 pushes).

Each package is called as its documentation shows, with the rows already in the form it takes
(made before the timing: float32 numpy arrays for deer_replay, cpprb and numpy; rlox's flat arrays
and uint8 flags; a TensorDict for TorchRL), so no peer is charged for a conversion. Prints a JSON line per round and a
summary with the ratios of each peer's median to deer_replay's (above 1: deer_replay is faster).
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time
from importlib.metadata import version

import numpy as np

import deer_replay as dr

OBS, ACT, BATCH, ADD = 11, 3, 256, 16
ALPHA, BETA = 0.6, 0.4


def rows(rng, n):
    return {"obs": rng.standard_normal((n, OBS), dtype=np.float32),
            "action": rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
            "reward": rng.standard_normal(n, dtype=np.float32),
            "next_obs": rng.standard_normal((n, OBS), dtype=np.float32),
            "done": rng.random(n) < 0.01}


class Deer:
    name = "deer_replay"

    def __init__(self, cap):
        self.u = dr.ReplayBuffer(cap, OBS, ACT, sampler="uniform", seed=0)
        self.p = dr.ReplayBuffer(cap, OBS, ACT, sampler="per", seed=0,
                                 per={"alpha": ALPHA, "beta_start": BETA, "beta_end": BETA})

    def fill(self, r):
        for buf in (self.u, self.p):
            buf.add(r["obs"], r["action"], r["reward"], r["next_obs"], r["done"])

    def ops(self, batch, td):
        def per():
            s = self.p.sample(BATCH)
            self.p.update_priorities(s["index"], td)
        rows = tuple(batch[k] for k in ("obs", "action", "reward", "next_obs", "done"))
        return {"per": per, "uniform": lambda: self.u.sample(BATCH),
                "add": lambda: self.u.add(*rows), "add_per": lambda: self.p.add(*rows)}


class Rlox:
    name = "rlox"

    def __init__(self, cap):
        import rlox
        self.u = rlox.ReplayBuffer(cap, OBS, ACT)
        self.p = rlox.PrioritizedReplayBuffer(capacity=cap, obs_dim=OBS, act_dim=ACT, alpha=ALPHA, beta=BETA)
        self.seed = 0

    @staticmethod
    def flat(r):
        """push_batch's arguments: flat arrays and uint8 flags (made before the timing)."""
        flags = r["done"].astype(np.uint8)
        return (r["obs"].ravel(), r["next_obs"].ravel(), r["action"].ravel(), r["reward"], flags,
                np.zeros_like(flags))

    def add(self, r):
        self.u.push_batch(*self.flat(r))

    @staticmethod
    def pushes(r):
        """The per-row push arguments (its PER buffer has no batch insert: one push per row)."""
        return [(r["obs"][i], r["action"][i], float(r["reward"][i]), bool(r["done"][i]), False, r["next_obs"][i])
                for i in range(len(r["reward"]))]

    def add_per(self, pushes):
        for p in pushes:
            self.p.push(*p)

    def fill(self, r):
        self.add(r)
        self.add_per(self.pushes(r))

    def next_seed(self):  # rlox's sample takes the seed of each draw
        self.seed += 1
        return self.seed

    def ops(self, batch, td):
        td64 = td.astype(np.float64)

        def per():
            s = self.p.sample(BATCH, self.next_seed())
            self.p.update_priorities(s["indices"], td64)
        flat, pushes = self.flat(batch), self.pushes(batch)
        return {"per": per, "uniform": lambda: self.u.sample(BATCH, self.next_seed()),
                "add": lambda: self.u.push_batch(*flat), "add_per": lambda: self.add_per(pushes)}


class Cpprb:
    name = "cpprb"

    def __init__(self, cap):
        import cpprb
        env = {"obs": {"shape": OBS}, "act": {"shape": ACT}, "rew": {}, "next_obs": {"shape": OBS}, "done": {}}
        self.u = cpprb.ReplayBuffer(cap, env)
        self.p = cpprb.PrioritizedReplayBuffer(cap, env, alpha=ALPHA)

    @staticmethod
    def add(buf, r):
        buf.add(obs=r["obs"], act=r["action"], rew=r["reward"], next_obs=r["next_obs"], done=r["done"])

    def fill(self, r):
        self.add(self.u, r)
        self.add(self.p, r)

    def ops(self, batch, td):
        def per():
            s = self.p.sample(BATCH, beta=BETA)
            self.p.update_priorities(s["indexes"], td)
        kw = {"obs": batch["obs"], "act": batch["action"], "rew": batch["reward"], "next_obs": batch["next_obs"],
              "done": batch["done"]}
        return {"per": per, "uniform": lambda: self.u.sample(BATCH),
                "add": lambda: self.u.add(**kw), "add_per": lambda: self.p.add(**kw)}


class TorchRL:
    name = "torchrl"

    def __init__(self, cap):
        import torch
        from tensordict import TensorDict
        from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer, TensorDictReplayBuffer
        torch.set_num_threads(1)
        self.torch, self.TensorDict = torch, TensorDict
        self.u = TensorDictReplayBuffer(storage=LazyTensorStorage(cap))
        self.p = TensorDictPrioritizedReplayBuffer(alpha=ALPHA, beta=BETA, storage=LazyTensorStorage(cap),
                                                   priority_key="td_error")

    def td(self, r):
        t = self.torch.from_numpy
        return self.TensorDict({k: t(v) for k, v in r.items()}, batch_size=[len(r["reward"])])

    def fill(self, r):
        self.u.extend(self.td(r))
        self.p.extend(self.td(r))

    def ops(self, batch, td):
        t = self.torch.from_numpy(td)

        def per():
            s = self.p.sample(BATCH)
            self.p.update_priority(s["index"], t)
        rows = self.td(batch)  # a TorchRL loop's env gives TensorDicts: made before the timing
        return {"per": per, "uniform": lambda: self.u.sample(BATCH),
                "add": lambda: self.u.extend(rows), "add_per": lambda: self.p.extend(rows)}


class Numpy:
    """The uniform buffer a script would write: preallocated arrays, fancy indexing."""
    name = "numpy"

    def __init__(self, cap):
        self.cap, self.n, self.pos = cap, 0, 0
        self.a = {k: np.zeros((cap,) + s, np.float32) for k, s in
                  (("obs", (OBS,)), ("action", (ACT,)), ("reward", ()), ("next_obs", (OBS,)), ("done", ()))}
        self.rng = np.random.default_rng(0)

    def fill(self, r):
        n = len(r["reward"])
        idx = (self.pos + np.arange(n)) % self.cap
        for k, v in r.items():
            self.a[k][idx] = v
        self.pos = int(idx[-1] + 1) % self.cap
        self.n = min(self.cap, self.n + n)

    def sample(self):
        i = self.rng.integers(0, self.n, BATCH)
        return {k: v[i] for k, v in self.a.items()}

    def ops(self, batch, td):
        return {"uniform": self.sample, "add": lambda: self.fill(batch)}


PEERS = (Deer, Rlox, Cpprb, TorchRL, Numpy)


def timed(fn, iters):
    fn()
    t0 = time.perf_counter_ns()
    for _ in range(iters):
        fn()
    return (time.perf_counter_ns() - t0) / iters / 1e3  # microseconds per call


def machine():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def installed(cls, cap):
    try:
        return cls(cap)
    except ImportError as e:
        print(f"{cls.name}: not installed ({e}); left out", file=sys.stderr)
        return None


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--iters", type=int, default=2000)
    p.add_argument("--capacity", type=int, default=1_000_000)
    args = p.parse_args()
    rng = np.random.default_rng(0)
    libs = [b for b in (installed(c, args.capacity) for c in PEERS) if b is not None]
    t0 = time.time()
    chunk = 100_000
    for start in range(0, args.capacity, chunk):
        r = rows(rng, min(chunk, args.capacity - start))
        for b in libs:
            b.fill(r)
    fill_s = time.time() - t0
    batch, td = rows(rng, ADD), rng.random(BATCH).astype(np.float32)
    ops = {b.name: b.ops(batch, td) for b in libs}
    results = {}
    for r in range(args.rounds):
        row = {}
        for op in ("per", "uniform", "add", "add_per"):
            for name, o in ops.items():
                if op in o:
                    row[f"{op}:{name}"] = timed(o[op], args.iters)
        for k, v in row.items():
            results.setdefault(k, []).append(v)
        print(json.dumps({"round": r, **{k: round(v, 2) for k, v in row.items()}}), flush=True)
    med = {k: statistics.median(v) for k, v in results.items()}
    ratio = {k: round(v / med[k.split(":")[0] + ":deer_replay"], 2) for k, v in med.items()
             if not k.endswith(":deer_replay")}
    versions = {"numpy": np.__version__, "deer_replay": dr.__version__}
    for b in libs:
        if b.name not in ("deer_replay", "numpy"):
            versions[b.name] = version(b.name)
    print(json.dumps({"machine": machine(), "cores": os.cpu_count(), "capacity": args.capacity,
                      "rounds": args.rounds, "iters": args.iters, "fill_s": round(fill_s, 1),
                      "median_us": {k: round(v, 2) for k, v in med.items()},
                      "peer_over_deer": ratio, "versions": versions}, indent=1))


if __name__ == "__main__":
    main()
