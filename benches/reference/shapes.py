"""The update both reference benchmarks time (`update.py`, PyTorch; `update_jax.py`, JAX): its
command-line arguments and their defaults (Hopper's dimensions, the paper's [256, 256] networks and
batch 256), in one place so the two do the same work."""
import argparse


def parser():
    """The shared arguments; a script adds its own before parsing."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--algo", choices=["sac", "td3"], default="sac")
    ap.add_argument("--obs", type=int, default=11)
    ap.add_argument("--act", type=int, default=3)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=300)
    return ap
