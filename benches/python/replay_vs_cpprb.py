"""deer_replay against cpprb 11 and a plain numpy buffer, from Python, at 1M transitions of
Hopper's widths (obs 11, action 3), float32 throughout.

    python benches/python/replay_vs_cpprb.py [--rounds 5] [--capacity 1000000]

Operations, each timed as the mean over ``--iters`` calls, the libraries interleaved within each
round (deer, cpprb, numpy, then the next round), medians over rounds:
- PER: sample 256 (alpha 0.6, beta 0.4) and update the 256 priorities, per update;
- add: a batch of 16 transitions into a full buffer (the ring wraps);
- uniform: sample 256 (deer's uniform sampler, cpprb's ReplayBuffer, numpy fancy indexing).

Allocations of one sample call, by tracemalloc (numpy reports its buffers to it; deer's arrays
are Rust vectors handed to numpy, which tracemalloc does not see, so deer's bytes are the batch's
own size, counted here from the arrays it returns). Prints a JSON line per round and a summary.
"""

import argparse
import json
import os
import platform
import statistics
import time
import tracemalloc

from importlib.metadata import version

import numpy as np

import cpprb
import deer_replay as dr

OBS, ACT, BATCH, ADD = 11, 3, 256, 16


def env_dict():
    return {"obs": {"shape": OBS}, "act": {"shape": ACT}, "rew": {}, "next_obs": {"shape": OBS}, "done": {}}


def rows(rng, n):
    return (rng.standard_normal((n, OBS), dtype=np.float32), rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
            rng.standard_normal(n, dtype=np.float32), rng.standard_normal((n, OBS), dtype=np.float32),
            (rng.random(n) < 0.01).astype(np.float32))


class Numpy:
    """The plain numpy uniform buffer a script would write: preallocated arrays, fancy indexing."""

    def __init__(self, cap):
        self.cap, self.n, self.pos = cap, 0, 0
        self.obs = np.zeros((cap, OBS), np.float32)
        self.act = np.zeros((cap, ACT), np.float32)
        self.rew = np.zeros(cap, np.float32)
        self.next_obs = np.zeros((cap, OBS), np.float32)
        self.done = np.zeros(cap, np.float32)
        self.rng = np.random.default_rng(0)

    def add(self, o, a, r, no, d):
        idx = (self.pos + np.arange(len(r))) % self.cap
        self.obs[idx], self.act[idx], self.rew[idx], self.next_obs[idx], self.done[idx] = o, a, r, no, d
        self.pos = int(idx[-1] + 1) % self.cap
        self.n = min(self.cap, self.n + len(r))

    def sample(self, k):
        i = self.rng.integers(0, self.n, k)
        return {"obs": self.obs[i], "action": self.act[i], "reward": self.rew[i], "next_obs": self.next_obs[i],
                "done": self.done[i]}


def fill(cap, rng):
    bufs = {
        "deer_per": dr.ReplayBuffer(cap, OBS, ACT, sampler="per", seed=0, per={"alpha": 0.6, "beta_start": 0.4, "beta_end": 0.4}),
        "deer_uniform": dr.ReplayBuffer(cap, OBS, ACT, sampler="uniform", seed=0),
        "cpprb_per": cpprb.PrioritizedReplayBuffer(cap, env_dict(), alpha=0.6),
        "cpprb_uniform": cpprb.ReplayBuffer(cap, env_dict()),
        "numpy_uniform": Numpy(cap),
    }
    chunk = 100_000
    for start in range(0, cap, chunk):
        o, a, r, no, d = rows(rng, min(chunk, cap - start))
        for name, b in bufs.items():
            if name.startswith("cpprb"):
                b.add(obs=o, act=a, rew=r, next_obs=no, done=d)
            else:
                b.add(o, a, r, no, d)
    return bufs


def per_step(name, b, rng):
    td = rng.random(BATCH).astype(np.float32)
    if name == "deer_per":
        s = b.sample(BATCH)
        b.update_priorities(s["index"], td)
    else:
        s = b.sample(BATCH, beta=0.4)
        b.update_priorities(s["indexes"], td)


def add_step(name, b, batch):
    o, a, r, no, d = batch
    if name.startswith("cpprb"):
        b.add(obs=o, act=a, rew=r, next_obs=no, done=d)
    else:
        b.add(o, a, r, no, d)


def timed(fn, iters):
    t0 = time.perf_counter_ns()
    for _ in range(iters):
        fn()
    return (time.perf_counter_ns() - t0) / iters / 1e3  # microseconds per call


def allocations(b, call):
    """tracemalloc's (blocks, bytes) still held by one call's result, and the result's own bytes."""
    call()
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    out = call()
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    diff = after.compare_to(before, "filename")
    arrays = out.values() if isinstance(out, dict) else []
    own = sum(v.nbytes for v in arrays if isinstance(v, np.ndarray))
    return {"traced_blocks": sum(d.count_diff for d in diff), "traced_bytes": sum(d.size_diff for d in diff),
            "arrays_bytes": own}


def machine():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--iters", type=int, default=2000)
    p.add_argument("--capacity", type=int, default=1_000_000)
    args = p.parse_args()
    rng = np.random.default_rng(0)
    t0 = time.time()
    bufs = fill(args.capacity, rng)
    fill_s = time.time() - t0
    add_batch = rows(rng, ADD)
    results = {k: [] for k in ("per:deer", "per:cpprb", "add:deer", "add:cpprb", "add:numpy",
                               "uniform:deer", "uniform:cpprb", "uniform:numpy")}
    for r in range(args.rounds):
        row = {
            "per:deer": timed(lambda: per_step("deer_per", bufs["deer_per"], rng), args.iters),
            "per:cpprb": timed(lambda: per_step("cpprb_per", bufs["cpprb_per"], rng), args.iters),
            "add:deer": timed(lambda: add_step("deer_per", bufs["deer_per"], add_batch), args.iters),
            "add:cpprb": timed(lambda: add_step("cpprb_per", bufs["cpprb_per"], add_batch), args.iters),
            "add:numpy": timed(lambda: add_step("numpy", bufs["numpy_uniform"], add_batch), args.iters),
            "uniform:deer": timed(lambda: bufs["deer_uniform"].sample(BATCH), args.iters),
            "uniform:cpprb": timed(lambda: bufs["cpprb_uniform"].sample(BATCH), args.iters),
            "uniform:numpy": timed(lambda: bufs["numpy_uniform"].sample(BATCH), args.iters),
        }
        for k, v in row.items():
            results[k].append(v)
        print(json.dumps({"round": r, **{k: round(v, 2) for k, v in row.items()}}), flush=True)
    med = {k: statistics.median(v) for k, v in results.items()}
    summary = {
        "machine": machine(), "cores": os.cpu_count(), "capacity": args.capacity,
        "rounds": args.rounds, "iters": args.iters, "fill_s": round(fill_s, 1),
        "median_us": {k: round(v, 2) for k, v in med.items()},
        "speedup": {
            "per (cpprb / deer)": round(med["per:cpprb"] / med["per:deer"], 2),
            "add 16 (cpprb / deer)": round(med["add:cpprb"] / med["add:deer"], 2),
            "uniform (cpprb / deer)": round(med["uniform:cpprb"] / med["uniform:deer"], 2),
            "uniform (numpy / deer)": round(med["uniform:numpy"] / med["uniform:deer"], 2),
        },
        "sample_allocations": {
            "deer_per": allocations(bufs["deer_per"], lambda: bufs["deer_per"].sample(BATCH)),
            "cpprb_per": allocations(bufs["cpprb_per"], lambda: bufs["cpprb_per"].sample(BATCH, beta=0.4)),
            "numpy_uniform": allocations(bufs["numpy_uniform"], lambda: bufs["numpy_uniform"].sample(BATCH)),
        },
        "versions": {"cpprb": version("cpprb"), "numpy": np.__version__},
    }
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
