"""Gravity deposition of discs into a box: the settled packing carries its own weight.

Discs of random radii start on a loose lattice with small random velocities and fall into a box
with frictionless walls under gravity; disc-disc friction and PFC local damping let them settle
(docs/physics.md: linear contacts, Coulomb friction with shear history, local damping
F <- F - alpha |F| sign(v)).

The physical check: once the packing has settled, the force the discs press on the bottom wall
equals their total weight, sum(m_i) x |g| (per metre of thickness: the model is 2D with unit
thickness, docs/physics.md "Units and signs"), within 1 %. The side walls are frictionless, so
they carry no vertical load, and a packing at rest has no net momentum change: the bottom wall
must carry everything.

Settled: the kinetic energy is below ``--settle-ratio`` (default 1e-7) times the potential energy
scale M |g| d_mean (total mass x gravity x mean disc diameter: the energy of lifting the whole
packing by one disc diameter). The run stops with exit code 1 if that does not happen within
``--max-time`` seconds of simulated time.

Writes a PNG of the settled packing with its force chains (``--out``).

    python apps/deposition.py --small --out /tmp/deposition.png
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from _common import G, check_outputs, non_negative, positive, report_check

import taichidem as td


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="deposition.py",
        description="Gravity deposition of discs into a box; checks that the bottom wall "
                    "carries the total weight of the settled packing within a tolerance.")
    p.add_argument("--small", action="store_true",
                   help="a small scene (100 discs) that finishes in a few seconds")
    p.add_argument("--discs", type=int, default=None,
                   help="number of discs (default 1000, or 100 with --small)")
    p.add_argument("--radius", type=positive, nargs=2, default=(0.0035, 0.005),
                   metavar=("MIN", "MAX"), help="disc radii drawn uniformly in [MIN, MAX] [m] "
                   "(default 0.0035 0.005)")
    p.add_argument("--friction", type=non_negative, default=0.5,
                   help="disc-disc friction coefficient mu (default 0.5; walls are frictionless)")
    p.add_argument("--stiffness", type=positive, default=1.0e6,
                   help="normal and shear stiffness kn = ks of discs and walls [N/m] (default "
                        "1e6: soft enough for a large time step, stiff enough that overlaps "
                        "stay below 1 %% of a radius)")
    p.add_argument("--local-damping", type=float, default=0.7,
                   help="PFC local damping coefficient alpha in [0, 1) (default 0.7)")
    p.add_argument("--settle-ratio", type=positive, default=1.0e-7,
                   help="settled when kinetic energy < RATIO x M |g| d_mean (default 1e-7)")
    p.add_argument("--max-time", type=positive, default=None,
                   help="give up after this much simulated time [s] (default 20, or 8 with "
                        "--small)")
    p.add_argument("--tolerance", type=positive, default=0.01,
                   help="relative tolerance of bottom-wall force vs weight (default 0.01 = 1 %%)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--height", type=int, default=600, help="PNG height [px] (default 600)")
    p.add_argument("--out", default="deposition.png",
                   help="PNG of the settled packing with force chains (default deposition.png)")
    return p


def build_scene(args, discs: int):
    rng = np.random.default_rng(args.seed)
    r_min, r_max = sorted(args.radius)
    columns = max(2, int(round(math.sqrt(discs))))
    rows = int(math.ceil(discs / columns))
    pitch = 2.0 * r_max * 1.1          # lattice spacing: no initial overlap
    width = columns * pitch
    height = rows * pitch + 4 * r_max  # room above the top row
    kn = args.stiffness
    walls = td.box_walls(width, height, kn_lateral=kn, kn_platen=kn)  # frictionless walls
    material = td.Material(density=2650.0, kn=kn, ks=kn, friction=args.friction)
    builder = td.WorldBuilder(materials=[material], walls=walls)
    for k in range(discs):
        i, j = k % columns, k // columns
        x = (i + 0.5) * pitch + rng.uniform(-0.04, 0.04) * pitch
        y = (j + 0.5) * pitch + r_max * 0.1
        builder.add_disc(radius=float(rng.uniform(r_min, r_max)), position=(x, y),
                         velocity=tuple(rng.normal(0.0, 0.05, 2)))
    return builder.finalize(gravity=(0.0, -G), local_damping=args.local_damping)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_outputs(parser, out=args.out)
    discs = args.discs if args.discs is not None else (100 if args.small else 1000)
    max_time = args.max_time if args.max_time is not None else (8.0 if args.small else 20.0)
    if discs < 2:
        parser.error("--discs must be at least 2")
    if not 0.0 <= args.local_damping < 1.0:
        parser.error("--local-damping must be in [0, 1)")
    if args.height < 100:
        parser.error("--height must be >= 100 px")
    started = time.perf_counter()
    td.init()
    try:
        desc = build_scene(args, discs)
    except ValueError as exc:   # a scene the flags describe that the builder refuses
        parser.error(str(exc))
    mass = float(np.sum(desc.body_mass))             # [kg per m of thickness]
    weight = mass * G                                # [N per m]
    d_mean = float(np.mean(2.0 * desc.disc_radius))  # [m]
    energy_scale = mass * G * d_mean                 # [J per m]
    # adapt_dt: the packing stiffens as contacts form, dt follows it
    with td.Simulation(desc, adapt_dt=True) as sim:
        print("effects:", ", ".join(sim.effects.names_on()))
        print(f"discs: {discs}, total mass {mass:.4g} kg/m, weight {weight:.6g} N/m, "
              f"dt {sim.dt:.3g} s")
        settled = False
        ratio = math.inf
        while sim.time < max_time:
            sim.run(duration=0.01)
            ratio = sim.energy().kinetic / energy_scale
            if not math.isfinite(ratio):
                print("the simulation blew up (non-finite kinetic energy)")
                return 1
            if ratio < args.settle_ratio:
                settled = True
                break
        print(f"settle rule: kinetic / (M |g| d_mean) = {ratio:.3g} < {args.settle_ratio:g}: "
              f"{'settled' if settled else 'NOT settled'} at t = {sim.time:.3f} s "
              f"({sim.step_count} steps)")
        force = sim.wall_loads().box_force
        bottom = float(force[2])
        print(f"wall forces [N/m]: left {force[0]:.4g}, right {force[1]:.4g}, "
              f"bottom {bottom:.6g}, top {force[3]:.4g}")
        snapshot = td.snapshot_of(sim, caption=f"{discs} discs settled, t = {sim.time:.2f} s")
        td.write_png(args.out, td.render_frame(snapshot, height=args.height))
        print(f"wrote {args.out}")
    ok = report_check("bottom-wall force = total weight [N/m]", bottom, weight, args.tolerance)
    print(f"run time {time.perf_counter() - started:.1f} s")
    return 0 if (settled and ok) else 1


if __name__ == "__main__":
    sys.exit(main())
