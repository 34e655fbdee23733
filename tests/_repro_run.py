"""Helper of tests/test_engine.py (thread-count reproducibility): step one random frictional world
with a given number of CPU threads and save its final state.

Usage: python tests/_repro_run.py THREADS OUT.npy STEPS [EARLY]
(with EARLY, the states after EARLY steps go to OUT.early.npy as well)
Taichi can be started only once per process, so each thread count runs in its own process; each
process steps the world in every launch mode (serial, parts in 2, parallel) and saves one row per
mode.
"""
import sys

import numpy as np


def build(seed: int = 7):
    """About 300 discs on a jittered square lattice (slight overlaps, random velocities) in a
    0.15 m box: friction, wall shear, gravity, viscous and local damping all on."""
    from taichidem.sample.builder import WorldBuilder
    from taichidem.scene.materials import Material
    from taichidem.scene.walls import box_walls
    rng = np.random.default_rng(seed)
    b = WorldBuilder(materials=(Material(density=2650.0, kn=1e6, ks=1e6, friction=0.5),
                                Material(density=1500.0, kn=2e6, ks=1e6, friction=0.3)),
                     walls=box_walls(0.15, 0.15, kn_lateral=1e6, kn_platen=2e6, ks=1e6,
                                     friction=0.4))
    spacing = 0.008
    for iy in range(18):
        for ix in range(18):
            pos = (0.006 + spacing * ix + rng.uniform(-5e-4, 5e-4),
                   0.006 + spacing * iy + rng.uniform(-5e-4, 5e-4))
            b.add_disc(radius=rng.uniform(0.0025, 0.0042), position=pos,
                       velocity=tuple(rng.normal(0.0, 0.5, 2)), spin=rng.normal(0.0, 20.0),
                       material=int(rng.integers(0, 2)))
    return b.finalize(gravity=(0.0, -9.81), local_damping=0.1, damping_normal=0.05,
                      damping_shear=0.05)


MODES = ("serial", "parts", "parallel")


def main(argv) -> int:
    threads, out, steps = int(argv[1]), argv[2], int(argv[3])
    early = int(argv[4]) if len(argv) > 4 else 0
    import taichidem
    taichidem.init(arch="cpu", precision="f64", threads=threads)
    from taichidem.engine import Simulation
    desc = build()
    rows, early_rows = [], []

    def row(w, s):
        st = w.state()
        return np.concatenate([st["body_position"].ravel(), st["body_velocity"].ravel(),
                               st["body_angle"], st["body_spin"], s.wall_loads().box_force,
                               [float(s.rebuild_count)]])
    for mode in MODES:
        s = Simulation(desc, safety=0.3, mode=mode, parts=2, max_overlap=None)
        w = s.world
        if early:
            s.run(early)
            early_rows.append(row(w, s))
        s.run(steps - early)
        rows.append(row(w, s))
        w.destroy()
    np.save(out, np.array(rows))
    if early:
        np.save(out[:-4] + ".early.npy", np.array(early_rows))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
