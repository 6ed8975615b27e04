#!/usr/bin/env bash
# The roofline of docs/benchmarks.md ("How close the update is to the machine"): five interleaved
# rounds of `deer bench roofline` and the jitted JAX update (benches/reference/update_jax.py, in
# .deps/jax-venv: python3 -m venv .deps/jax-venv && .deps/jax-venv/bin/pip install jax optax), SAC
# and TD3 at Hopper's shapes, with a running study paused (SIGSTOP) for the two minutes it takes.
cd "$(git rev-parse --show-toplevel)"
pkill -STOP -f 'runs/bin/deer-d3323e6'
sleep 2
for r in 1 2 3 4 5; do
  for a in sac td3; do
    target/release/deer bench roofline --algo $a --steps 1000 > docs/results/roofline/roof-$a-$r.json
    .deps/jax-venv/bin/python benches/reference/update_jax.py --algo $a --steps 1000 > docs/results/roofline/jax-$a-$r.json
  done
done
pkill -CONT -f 'runs/bin/deer-d3323e6'
echo done
