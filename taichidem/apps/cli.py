"""Flags and names shared by the apps: presets, sample ids, range-checked argument types.

Owns: ``PRESETS`` (the boxes the apps offer), ``SERVO_INTERVAL`` per preset, the paper's sample
ids, ``ranged`` / ``edge_count`` argument types (a bad value is one argparse error naming the
flag and the allowed range, exit code 2), and the flag groups ``add_sample_flags`` and
``add_runtime_flags``.
"""
from __future__ import annotations

import argparse
import math

from taichidem import paper

PRESETS = {
    # box [m]; the particle sizes are the paper's in every preset
    "paper": dict(width=paper.BOX_WIDTH, height=paper.BOX_HEIGHT),
    "quick": dict(width=0.1, height=0.2),
    "tiny": dict(width=0.06, height=0.12),   # smoke tests: a few dozen particles
}
# Steps between servo updates per preset. Every step for the paper preset: with an update every
# 10 steps the lateral walls lag behind the dilating sample and sigma_3 runs 2-5 % above
# sigma_0 (measured, README); every step holds it within ~0.6 % on average for ~12-17 % more
# time. The quick preset keeps 10 (each update is a kernel launch: 2.2x the time there).
SERVO_INTERVAL = {"paper": 1, "quick": 10, "tiny": 10}
PAPER_IDS = {4: "S-1", 6: "S-2", 8: "S-3", 0: "S-4"}


def sample_id(edges: int) -> str:
    return PAPER_IDS.get(edges, f"S-n{edges}")


def edge_count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--edges {text!r}: must be 0 (discs) or an integer >= 3")
    if n != 0 and n < 3:
        raise argparse.ArgumentTypeError(f"--edges {n}: must be 0 (discs) or an integer >= 3")
    return n


def ranged(name, low, high, *, low_open=True, high_open=False, kind=float):
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: not a number")
        if not math.isfinite(v) or (v <= low if low_open else v < low) or \
                (high is not None and (v >= high if high_open else v > high)):
            lo = "(" if low_open else "["
            hi = ")" if high_open else "]"
            raise argparse.ArgumentTypeError(
                f"{name} {text}: out of range, allowed {lo}{low}, {'inf' if high is None else high}{hi}")
        return v
    return parse


def add_sample_flags(p: argparse.ArgumentParser) -> None:
    """--element-size and --seed, shared by the apps that make samples."""
    p.add_argument("--element-size", type=ranged("--element-size", 0.0, 0.02), default=paper.ELEMENT_SIZE,
                   help="mesh element size h [m] of the polygon clumps, in (0, 0.02] (default 0.003)")
    p.add_argument("--seed", type=ranged("--seed", 0, None, low_open=False, kind=int), default=1,
                   help="random seed of the samples (default 1)")


def add_runtime_flags(p: argparse.ArgumentParser) -> None:
    """--arch and --threads, shared by the apps that start Taichi."""
    p.add_argument("--arch", choices=["cpu", "cuda", "vulkan", "gpu"], default="cpu",
                   help="Taichi backend (default cpu; gpu tries cuda then vulkan)")
    p.add_argument("--threads", type=ranged("--threads", 1, None, low_open=False, kind=int), default=None,
                   help="CPU threads (default: all cores)")
