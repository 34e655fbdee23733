"""What a timed motion costs: ``python -m taichidem.bench --motion``.

Owns: ``motion_cost`` - a bed of 2000 discs (friction 0.5, e = 0.5) under a segment-wall cap,
the cap still (no ``motion`` effect: the step as before) or moved by a sine (``td.Sine``: the
``motion`` effect compiled in), timed in interleaved rounds of 2000 steps each in serial mode,
the medians per step and the median of the rounds' ratios (the bed settles as the rounds go and
a step costs more: each round times both at about the same state, so its ratio is the figure).
"""
from __future__ import annotations

import statistics
import time

import numpy as np

from taichidem.engine.simulation import Simulation
from taichidem.sample.builder import WorldBuilder
from taichidem.scene import Material, SegmentWall, Sine, box_walls


def _bed(cap: dict):
    rng = np.random.default_rng(1)
    b = WorldBuilder(materials=[Material(friction=0.5, restitution=0.5)], walls=box_walls(0.4, 0.4))
    for i in range(50):
        for j in range(40):
            b.add_disc(radius=0.0035 * (1 + 0.1 * rng.random()), position=(0.004 + 0.008 * i, 0.004 + 0.008 * j))
    wall = SegmentWall(points=[(0.0, 0.33), (0.4, 0.33)], kn=1e8, **cap)
    return b.finalize(gravity=(0.0, -9.81), segment_walls=[wall])


def motion_cost(rounds: int = 7, steps: int = 2000) -> dict:
    """Median seconds per step of the still and the sine-moved cap, the median of the rounds'
    ratios sine / still, and every round."""
    cases = {"still": {}, "sine": dict(displacement=(Sine(0.002, 10.0), 0.0))}
    sims = {k: Simulation(_bed(v), mode="serial") for k, v in cases.items()}
    try:
        for s in sims.values():
            s.run(steps)   # compiled and settling
        times: dict[str, list[float]] = {k: [] for k in sims}
        for _ in range(rounds):
            for k, s in sims.items():
                t0 = time.perf_counter()
                s.run(steps)
                times[k].append((time.perf_counter() - t0) / steps)
    finally:
        for s in sims.values():
            s.destroy()
    med = {k: statistics.median(v) for k, v in times.items()}
    paired = [a / b for a, b in zip(times["sine"], times["still"], strict=True)]
    return dict(discs=2000, steps=steps, rounds=rounds, median_s_per_step=med,
                ratio_sine_over_still=statistics.median(paired),
                round_us_per_step={k: [round(x * 1e6, 2) for x in v] for k, v in times.items()})
