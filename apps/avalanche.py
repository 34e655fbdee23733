"""A clump avalanche (granular dam break): a pile of polygon clumps collapses when its dam opens.

Random convex polygons (``td.make_particle``: the paper's Eq. 1-3 polygons meshed into discs, each
a rigid clump, docs/physics.md "Particles") are stacked in a column against the left wall of a
box, held on the right by the right wall placed close to the column. Gravity, disc-disc friction
and wall friction act (the walls have ks > 0 and friction > 0, which switches wall shear on);
there is no viscous and no local damping, so friction is the only sink of energy.

1. Settle: the column falls onto the floor and comes to rest against its dam (kinetic energy
   below ``--settle-ratio`` x M |g| R, R the mean circumscribed radius, or ``--settle-time``).
2. Release: the right wall moves out to the far end of the box at ``--wall-speed``
   (``Simulation.set_wall_velocity``) and stops there; the pile collapses and runs out.

The checks (energies per metre of thickness, docs/physics.md "Units and signs"), with
E = kinetic + elastic + U (``Simulation.energy().total``) and U = sum(m_i g y_i) the potential
energy (``Simulation.energy().potential``):

- energy is never created: at every sample of the collapse E - (E at release) <= 1 % of the
  final potential drop U_release - U_end. A moving wall can only take energy out
  (the pile pushes a wall that moves away from it); friction only dissipates.
- the collapsed pile comes to rest: E_kinetic <= 1e-3 x the potential drop (``--rest-ratio``)
  at every sample of ``--rest-hold`` seconds (default 0.2), reached within ``--collapse-time``
  seconds after the release; the largest ratio over that hold is reported.
- the pile did collapse: its front runs out past the dam by at least half the column's width
  (so the two checks above are about a real avalanche, not a pile that stayed put).

Writes a GIF of the collapse (``--out``, ``--frames`` frames) with td.GifWriter.

    python apps/avalanche.py --small --out /tmp/avalanche.gif
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from _common import G, check_outputs, count, positive, report_check

import taichidem as td


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="avalanche.py",
        description="Granular dam break of polygon clumps under gravity with wall friction; "
                    "checks that energy is never created and that the collapsed pile comes "
                    "to rest.")
    p.add_argument("--small", action="store_true",
                   help="a small pile (3 x 6 clumps, 6 GIF frames) that finishes in seconds")
    p.add_argument("--columns", type=count, default=None,
                   help="clumps per row of the initial column (default 6, or 3 with --small)")
    p.add_argument("--rows", type=count, default=None,
                   help="rows of clumps in the initial column (default 12, or 6 with --small)")
    p.add_argument("--edges", type=int, nargs=2, default=(5, 7), metavar=("MIN", "MAX"),
                   help="polygon edge counts drawn uniformly in [MIN, MAX] (default 5 7)")
    p.add_argument("--radius", type=positive, default=0.008,
                   help="largest circumscribed radius of a polygon [m]; radii are drawn in "
                        "[0.75, 1] x this (default 0.008)")
    p.add_argument("--element-size", type=positive, default=0.004,
                   help="target mesh element size h of the clumps [m] (default 0.004)")
    p.add_argument("--friction", type=float, default=0.5,
                   help="disc-disc friction coefficient (default 0.5)")
    p.add_argument("--wall-friction", type=float, default=0.5,
                   help="wall friction coefficient; walls get ks = kn (default 0.5)")
    p.add_argument("--stiffness", type=positive, default=1.0e6,
                   help="kn = ks of discs and walls [N/m] (default 1e6)")
    p.add_argument("--runout-factor", type=positive, default=4.0,
                   help="box width / initial column width (default 4)")
    p.add_argument("--wall-speed", type=positive, default=2.0,
                   help="speed at which the dam (right wall) moves out [m/s] (default 2)")
    p.add_argument("--settle-ratio", type=positive, default=1.0e-5,
                   help="settled when kinetic energy < RATIO x M |g| R (default 1e-5)")
    p.add_argument("--settle-time", type=positive, default=2.0,
                   help="longest settling time before the release [s] (default 2)")
    p.add_argument("--collapse-time", type=positive, default=6.0,
                   help="longest simulated time after the release [s] (default 6)")
    p.add_argument("--rest-ratio", type=positive, default=1.0e-3,
                   help="at rest when kinetic energy <= RATIO x potential drop (default 1e-3)")
    p.add_argument("--rest-hold", type=positive, default=0.2,
                   help="the pile must stay at rest this long [s] (default 0.2)")
    p.add_argument("--energy-tolerance", type=positive, default=0.01,
                   help="allowed energy excess as a fraction of the potential drop (default 0.01)")
    p.add_argument("--frames", type=count, default=None,
                   help="GIF frames over the collapse (default 40, or 6 with --small)")
    p.add_argument("--fps", type=positive, default=10.0, help="GIF frames per second (default 10)")
    p.add_argument("--height", type=int, default=None,
                   help="GIF height [px] (default 500, or 400 with --small)")
    p.add_argument("--seed", type=int, default=3, help="random seed (default 3)")
    p.add_argument("--out", default="avalanche.gif", help="GIF of the collapse (default avalanche.gif)")
    return p


def build_scene(args, columns: int, rows: int):
    """Clumps on a grid in the left part of the box (no initial overlap: the grid pitch is
    one circumscribed diameter), random shapes and orientations; the right wall at the column."""
    rng = np.random.default_rng(args.seed)
    lo, hi = sorted(args.edges)
    radius = args.radius
    pitch = 2.0 * radius * 1.02
    column_width = columns * pitch
    width = args.runout_factor * column_width
    height = rows * pitch * 1.1 + 2 * radius
    kn = args.stiffness
    left, _, bottom, top = td.box_walls(width, height, kn_lateral=kn, kn_platen=kn, ks=kn,
                                        friction=args.wall_friction)
    dam = td.Wall(column_width, kn=kn, ks=kn, friction=args.wall_friction)
    material = td.Material(density=2650.0, kn=kn, ks=kn, friction=args.friction)
    builder = td.WorldBuilder(materials=[material], walls=(left, dam, bottom, top))
    radii = []
    for j in range(rows):
        for i in range(columns):
            r = radius * float(rng.uniform(0.75, 1.0))
            clump = td.make_particle(int(rng.integers(lo, hi + 1)), r, rng, args.element_size)
            builder.add_clump(clump, position=((i + 0.5) * pitch, (j + 0.5) * pitch * 1.1),
                              angle=float(rng.uniform(0.0, 2.0 * math.pi)))
            radii.append(r)
    return builder.finalize(gravity=(0.0, -G)), width, column_width, float(np.mean(radii))


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_outputs(parser, out=args.out)
    columns = args.columns or (3 if args.small else 6)
    rows = args.rows or (6 if args.small else 12)
    frames = args.frames or (6 if args.small else 40)
    height_px = args.height or (400 if args.small else 500)
    if height_px < 100:
        parser.error("--height must be >= 100 px")
    if args.friction < 0 or args.wall_friction <= 0:
        parser.error("--friction must be >= 0 and --wall-friction > 0 (wall shear needs it)")
    if args.runout_factor <= 1.0:
        parser.error("--runout-factor must be > 1")
    if min(args.edges) < 3:
        parser.error("--edges must be >= 3")
    started = time.perf_counter()
    td.init()
    try:
        desc, width, column_width, r_mean = build_scene(args, columns, rows)
    except ValueError as exc:   # a scene the flags describe that the builder refuses
        parser.error(str(exc))
    mass = np.asarray(desc.body_mass)                  # [kg per m]
    settle_scale = float(mass.sum()) * G * r_mean     # [J per m]

    # Verlet skin of half an element: the default (0.2 x the largest disc radius) would rebuild
    # the neighbour list every few steps while the pile runs out
    # adapt_dt: the contact network stiffens as the pile forms, dt follows it
    with td.Simulation(desc, skin=0.5 * args.element_size, adapt_dt=True) as sim:
        print("effects:", ", ".join(sim.effects.names_on()))
        print(f"{desc.body_count} clumps of {desc.disc_count} discs, column {column_width:.3f} m "
              f"wide, box {width:.3f} m")

        # 1. settle against the dam
        ratio = math.inf
        while sim.time < args.settle_time:
            sim.run(duration=0.01)
            ratio = sim.energy().kinetic / settle_scale
            if ratio < args.settle_ratio:
                break
        state = "settled" if ratio < args.settle_ratio else "not settled (released anyway)"
        print(f"{state}: kinetic / (M |g| R) = {ratio:.3g} (rule < {args.settle_ratio:g}) "
              f"at t = {sim.time:.3f} s")
        if not math.isfinite(ratio):
            print("the simulation blew up (non-finite kinetic energy)")
            return 1
        release = sim.time
        start = sim.energy()
        u0, e0 = start.potential, start.total
        view = (-0.02 * width, 1.02 * width, -0.02 * width, desc.walls[3].position + 0.02 * width)
        force_scale = None

        # 2. release: the dam moves out to the far end of the box, then stops
        wall_time = (width - column_width) / args.wall_speed
        sample = min(0.01, wall_time / 4)
        total = wall_time + args.collapse_time
        frame_times = release + np.linspace(0.0, min(total, wall_time + 1.2), frames)
        excess_max = -math.inf
        rest_since, rest_window = None, []     # since when at rest; kinetic / drop since then
        gif = td.GifWriter(args.out, fps=args.fps)
        next_frame = 0
        try:
            sim.set_wall_velocity([0.0, args.wall_speed, 0.0, 0.0])
            wall_moving = True
            while True:
                t = sim.time - release
                if wall_moving and t >= wall_time - 1e-12:
                    sim.set_wall_velocity([0.0, 0.0, 0.0, 0.0])
                    wall_moving = False
                while next_frame < frames and sim.time >= frame_times[next_frame] - 1e-9:
                    snap = td.snapshot_of(sim, caption=f"t = {t:.2f} s after release")
                    if force_scale is None:
                        force_scale = float(snap.contact_force.max()) if snap.contact_count else 1.0
                    gif.append(td.render_frame(snap, height=height_px, view=view,
                                               force_scale=force_scale))
                    next_frame += 1
                energy = sim.energy()
                if not math.isfinite(energy.total):
                    print("the simulation blew up (non-finite energy)")
                    return 1
                drop = u0 - energy.potential
                if t > 0:
                    excess_max = max(excess_max, energy.total - e0)
                ratio = energy.kinetic / drop if drop > 0 else math.inf
                if not wall_moving and ratio <= args.rest_ratio:
                    rest_since = t if rest_since is None else rest_since
                    rest_window.append(ratio)
                else:
                    rest_since, rest_window = None, []
                if t >= total or (next_frame >= frames and rest_since is not None
                                  and t - rest_since >= args.rest_hold):
                    break
                step = 0.01
                if wall_moving:
                    step = min(sample, max(wall_time - t, 1e-9))
                sim.run(duration=step)
        finally:
            gif.close()
        print(f"wrote {args.out} ({gif.frame_count} frames)")
        bodies, discs = sim.bodies(), sim.discs()
        front = float(np.max(discs.position[:, 0] + discs.radius))
        print(f"end: t = {sim.time - release:.3f} s after release, {sim.step_count} steps, "
              f"dam at x = {sim.box()[1]:.3f} m, front at x = {front:.3f} m, potential drop "
              f"{drop:.4g} J/m, kinetic {sim.energy().kinetic:.3g} J/m, max speed "
              f"{float(np.max(np.linalg.norm(bodies.velocity, axis=1))):.3g} m/s")
    if rest_since is not None:
        print(f"at rest from t = {rest_since:.3f} s after release (kinetic <= {args.rest_ratio:g} "
              f"x potential drop), held for {t - rest_since:.3f} s")
    else:
        print(f"NOT at rest within {total:.3f} s after release")
    ok = report_check("max (E - E0) / potential drop",
                      excess_max / drop if drop > 0 else math.inf, 0.0, args.energy_tolerance,
                      "at-most")
    rest = max(rest_window) if rest_since is not None else ratio
    ok &= report_check("kinetic / potential drop over the rest hold", rest, 0.0, args.rest_ratio,
                       "at-most") and rest_since is not None
    ok &= report_check("runout past the dam / column width", (front - column_width) / column_width,
                       0.5, 0.0, "at-least")
    print(f"run time {time.perf_counter() - started:.1f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
