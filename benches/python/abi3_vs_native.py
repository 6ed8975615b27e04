"""deer_replay's abi3 wheel against a wheel built for one CPython (docs/python.md, "One wheel"):
add 16 rows, uniform sample 256, PER sample 256 + update, at 200 000 transitions of Hopper's widths.

    python benches/python/abi3_vs_native.py SITE   # SITE: a folder holding an unpacked wheel

Prints one JSON line of microseconds per call; run it for each wheel, interleaved, several rounds.
"""
import sys, time, json, numpy as np
sys.path.insert(0, sys.argv[1])
import deer_replay as dr
rng = np.random.default_rng(0)
N, OBS, ACT = 200_000, 11, 3
def timed(f, iters):
    t0 = time.perf_counter()
    for _ in range(iters): f()
    return (time.perf_counter() - t0) / iters * 1e6
out = {}
for sampler in ("uniform", "per"):
    b = dr.ReplayBuffer(N, OBS, ACT, sampler=sampler, seed=0)
    o = rng.standard_normal((1000, OBS), dtype=np.float32); a = rng.uniform(-1, 1, (1000, ACT)).astype(np.float32)
    r = rng.standard_normal(1000).astype(np.float32); d = np.zeros(1000, bool)
    for k in range(N // 1000): b.add(o, a, r, o, d, step=k * 1000)
    o16, a16, r16, d16 = o[:16].copy(), a[:16].copy(), r[:16].copy(), d[:16].copy()
    step = [N]
    def add():
        b.add(o16, a16, r16, o16, d16, step=step[0]); step[0] += 16
    if sampler == "uniform":
        out["add16_us"] = timed(add, 20000)
        out["uniform256_us"] = timed(lambda: b.sample(256), 5000)
    else:
        td = np.ones(256, np.float32)
        def per():
            x = b.sample(256); b.update_priorities(x["index"], td)
        out["per256_us"] = timed(per, 5000)
print(json.dumps(out))
