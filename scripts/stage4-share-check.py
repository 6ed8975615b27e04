#!/usr/bin/env python3
"""Stage 4's timing-control check (docs/study.md; run from the repository root): per seed and window (the 5000 updates before +5k ... +30k steps
after the change), the realised share of draws on transitions inserted after the true change step,
from each branch's share.csv (sum of `post` over sum of `batch`), DEER against its timing control."""
import csv, glob, statistics
root = "docs/results/runs/halfcheetah"
def windows(arm, seed):
    f = glob.glob(f"{root}/{arm}/s{seed}/*/share.csv")
    if not f: return None
    post, draws = [0] * 6, [0] * 6
    for r in csv.DictReader(open(f[0])):
        k = (int(r["step"]) - 150001) // 5000
        if 0 <= k < 6:
            post[k] += int(r["post"]); draws[k] += int(r["batch"])
    return [100 * p / d for p, d in zip(post, draws)]
seeds = [s for s in range(40, 50) if windows("s4+deer+a0.4+b0.4", s) and windows("s4+deer-share+a0.4+b0.4", s)]
d = {s: windows("s4+deer+a0.4+b0.4", s) for s in seeds}; c = {s: windows("s4+deer-share+a0.4+b0.4", s) for s in seeds}
print("seeds", seeds)
for i, k in enumerate(range(5, 31, 5)):
    md, mc = statistics.mean(d[s][i] for s in seeds), statistics.mean(c[s][i] for s in seeds)
    gaps = [abs(d[s][i] - c[s][i]) for s in seeds]
    # binomial standard error of DEER's realised share over the window's 5000 x 256 draws, at DEER's share
    se = max((p / 100 * (1 - p / 100) / (5000 * 256)) ** 0.5 * 100 for p in (d[s][i] for s in seeds))
    print(f"+{k}k: DEER {md:.2f} %, control {mc:.2f} %, largest per-seed gap {max(gaps):.3f} pp (2 SE at most {2*se:.3f})")
