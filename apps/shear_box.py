"""A direct shear box of discs: the residual friction against da Cruz et al.'s mu_min.

The box is built of segment walls (``td.SegmentWall``), all frictionless, so that the only
shear force on the sample is the normal push of the moving frame:

- the lower half: a U of height h (the shear plane at its top), fixed, and a fixed flange (its
  own wall) from its right corner outwards: the floor of the gap the frame opens there;
- the upper half: a frame of two vertical walls that moves right at ``--speed``, the left one
  with a flange outwards that covers the part of the lower half the frame uncovers (no disc
  can leave through the shear plane);
- a cap wider than the box by the largest displacement, a force servo at ``--stress`` x L.

Discs of radii uniform in [0.8, 1.2] x ``--radius`` (the +-20 % polydispersity of da Cruz et
al.) start on a jittered loose lattice with small random velocities, fall under gravity and are
consolidated by the cap (a servo capped at 0.2 m/s, 0.05 m/s while shearing) at
``--prepare-friction`` with local damping 0.7, until the cap carries
its target within 1 % at the unbalanced-force ratio ``--settle``; the box is then rebuilt
without gravity (the normal stress is far above the sample's weight) with its shear plane at the middle of the
consolidated sample (the springs start from the overlaps) and sheared without local damping
(only the contacts' dashpots, ``--restitution``).

Measured every 0.2 % of L of displacement delta, on the shear plane where the halves overlap
(length L - delta, the area correction of a direct shear test): the shear stress
tau = -(F_x of the frame) / (L - delta) and the normal stress sigma = (cap load - flange load) /
(L - delta) (the upper half's discs over the right gap rest on the flange, not on the lower
half), and the cap's height (dilatancy). The residual stress ratio is the mean tau / sigma over
the last ``--residual`` of the displacement.

Checks: the cap holds ``--stress`` within 1 % (mean over the shear); the horizontal forces on
the frame and on the lower half balance within 5 % of the shear force (quasi-static: no net
momentum change); every disc is still in the box.

Compared (printed, not checked): the residual ratio with the published value of da Cruz, Emam,
Prochnow, Roux & Chevoir, Phys. Rev. E 72, 021309 (2005), plane shear of 2D discs with
interparticle friction 0.4 and +-20 % polydispersity: mu(I) = mu_min + b I with mu_min = 0.26
and b ~ 1.1, at the box's inertial number I = (v / (10 d)) d / sqrt(sigma / rho) (a shear band
ten diameters thick). A direct shear box is not a plane shear cell: the band is set by the box,
the stress in it is not uniform, and the frame's ends push on it. Measured (AMD EPYC): the
default box 0.355 at seed 1 (+36.2 %, peak 0.454), 0.375 and 0.369 at seeds 2 and 3 (+43.9 %,
+41.5 %); ``--small`` 0.320 (+22.8 %). Without the flange's share of the cap load taken out of
sigma, seed 1 read 0.321 (so the discs over the gap carry about a tenth of the cap load at
10-15 % of L; the flange was then part of the lower wall, a slightly other trajectory). The
box reads higher than the plane shear law at every seed tried. Nothing is tuned to it.

    python apps/shear_box.py --small --out /tmp/shear_box.png
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from _common import (
    B_SLOPE,
    DENSITY,
    MU_MIN,
    check_outputs,
    count,
    finish,
    non_negative,
    positive,
    report_check,
    report_compare,
    restitution,
)

import taichidem as td


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="shear_box.py",
        description="Direct shear of a box of discs at constant normal stress; the residual "
                    "stress ratio against da Cruz et al. (2005)'s mu(I) of 2D discs.")
    p.add_argument("--small", action="store_true",
                   help="a small box (24 x 10 mean diameters) sheared to 10 %% of its length: "
                        "finishes in seconds (for the tests)")
    p.add_argument("--radius", type=positive, default=0.0015,
                   help="mean disc radius [m]; radii uniform in [0.8, 1.2] x this (default 0.0015)")
    p.add_argument("--length", type=positive, default=None,
                   help="box length L in mean diameters (default 40, or 24 with --small)")
    p.add_argument("--height", type=positive, default=None,
                   help="sample height in mean diameters (default 16, or 10 with --small)")
    p.add_argument("--stress", type=positive, default=2.0e4,
                   help="normal stress on the cap [Pa] (default 2e4)")
    p.add_argument("--speed", type=positive, default=0.02,
                   help="speed of the upper frame [m/s] (default 0.02)")
    p.add_argument("--displacement", type=positive, default=None,
                   help="shear displacement as a share of L (default 0.15, or 0.1 with --small)")
    p.add_argument("--residual", type=positive, default=0.4,
                   help="residual part: the last share of the displacement (default 0.4)")
    p.add_argument("--friction", type=non_negative, default=0.4,
                   help="disc-disc friction coefficient (default 0.4, as da Cruz et al.)")
    p.add_argument("--prepare-friction", type=non_negative, default=0.1,
                   help="disc-disc friction while the sample is consolidated (default 0.1: a "
                        "dense sample; the shear runs at --friction)")
    p.add_argument("--restitution", type=restitution, default=0.5,
                   help="restitution of the contacts' dashpots, in (0, 1] (default 0.5)")
    p.add_argument("--stiffness", type=positive, default=2.0e7,
                   help="kn = ks of the discs [N/m] (default 2e7: kn / (sigma x 1 m) = 1000)")
    p.add_argument("--settle", type=positive, default=1.0e-3,
                   help="consolidated at this unbalanced-force ratio (default 1e-3)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--samples", type=count, default=None,
                   help="samples of the stresses (default: one per 0.2 %% of L)")
    p.add_argument("--out", default=None, help="PNG of the sheared box with force chains")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the results as JSON")
    return p


def lattice(rng, r_mean, length, height):
    """Radii, centres and velocities of discs on a loose lattice (pitch 2.5 largest radii,
    each centre moved at random by up to 0.1 pitch, velocities up to 0.1 m/s) in a strip
    ``length`` [m] wide from (0, 0), row by row until the discs' area is 0.83 x length x
    ``height``: random enough that the packing does not keep the lattice's columns."""
    r_max = 1.2 * r_mean
    pitch = 2.5 * r_max
    columns = int(length / pitch)
    radii, centres, area = [], [], 0.0
    while area < 0.83 * length * height:
        k = len(radii)
        r = r_mean * float(rng.uniform(0.8, 1.2))
        radii.append(r)
        centres.append(((k % columns + 0.5) * pitch, (k // columns + 0.5) * pitch))
        area += math.pi * r * r
    centres = np.array(centres) + rng.uniform(-0.1, 0.1, (len(radii), 2)) * pitch
    return np.array(radii), centres, rng.uniform(-0.1, 0.1, (len(radii), 2))


def scene(args, box, radii, positions, walls, *, friction, gravity=0.0, velocities=None):
    """The discs (at disc-disc ``friction``) with the segment walls ``walls`` in a domain box
    ``box`` = (width, height), under ``gravity`` [m/s^2] downwards; local damping compiled in
    (0.7 while consolidating, off while shearing)."""
    kn = args.stiffness
    mat = td.Material(density=DENSITY, kn=kn, ks=kn, friction=friction, restitution=args.restitution)
    builder = td.WorldBuilder(materials=[mat], walls=td.box_walls(*box, kn_lateral=kn, kn_platen=kn))
    for k, (r, p) in enumerate(zip(radii, positions)):
        v = (0.0, 0.0) if velocities is None else tuple(map(float, velocities[k]))
        builder.add_disc(radius=float(r), position=(float(p[0]), float(p[1])), velocity=v)
    return builder.finalize(gravity=(0.0, -gravity), local_damping=0.7, segment_walls=walls,
                            effects={"local_damping": True})


def cap(args, x0, length, reach, y, speed):
    return td.SegmentWall(points=[(x0 - reach, y), (x0 + length + reach, y)], kn=args.stiffness,
                          servo_force=args.stress * length, servo_direction=(0.0, -1.0),
                          servo_speed=speed, name="cap")


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_outputs(parser, out=args.out, json=args.json)
    if args.residual >= 1:
        parser.error("--residual must be in (0, 1)")
    d = 2.0 * args.radius
    length = (args.length or (24.0 if args.small else 40.0)) * d
    height = (args.height or (10.0 if args.small else 16.0)) * d
    travel = (args.displacement or (0.1 if args.small else 0.15)) * length
    if length < 8 * d or height < 4 * d:
        parser.error("--length must be >= 8 and --height >= 4 mean diameters")
    if travel > 0.5 * length:
        parser.error("--displacement must be at most 0.5 (of L)")
    started = time.perf_counter()
    td.init()
    rng = np.random.default_rng(args.seed)
    radii, centres, velocities = lattice(rng, args.radius, length, height)
    reach = travel + 2 * d                    # flanges and cap reach past the largest displacement
    x0 = y0 = reach + d                       # the box's inner lower-left corner in the domain
    fill_top = float(centres[:, 1].max()) + 1.2 * args.radius + 0.5 * d
    box = (2 * x0 + length, y0 + fill_top + 2 * d)
    container = td.SegmentWall(points=[(x0, y0 + fill_top), (x0, y0), (x0 + length, y0),
                                       (x0 + length, y0 + fill_top)], kn=args.stiffness, name="box")
    start = centres + [x0 + 0.05 * d, y0 + 0.05 * d]
    try:
        desc = scene(args, box, radii, start, [container, cap(args, x0, length, reach, y0 + fill_top, 0.2)],
                     friction=args.prepare_friction, gravity=9.81, velocities=velocities)
    except ValueError as exc:
        parser.error(str(exc))
    mass = DENSITY * math.pi * radii ** 2

    # 1. consolidate under the cap
    with td.Simulation(desc, adapt_dt=True) as sim:
        print("effects:", ", ".join(sim.effects.names_on()))
        why = "time"   # the cap closes in at its speed cap, then the sample settles
        while sim.time < 5.0:
            sim.run(duration=0.01)
            load = float(sim.wall_loads().segment_walls.force[1, 1])
            if abs(load / (args.stress * length) - 1) < 0.01 and sim.unbalanced_ratio() <= args.settle:
                why = "unbalanced"
                break
        settled = sim.bodies().position
        top = float(sim.wall_loads().segment_walls.pivot[1, 1])
        print(f"{len(radii)} discs (d = {d * 1e3:.3g} mm) consolidated at {args.stress:g} Pa: "
              f"stopped by {why} at t = {sim.time:.3f} s ({sim.step_count} steps), sample height "
              f"{(top - y0) * 1e3:.4g} mm")
    if why != "unbalanced":
        print(f"the sample did not consolidate to --settle {args.settle:g} in 5 s")
        return 1
    sample_h = top - y0
    h = y0 + 0.5 * sample_h                   # the shear plane
    gap = 0.1 * 0.8 * args.radius             # the frame's bottom above the shear plane
    xr = x0 + length
    lower = td.SegmentWall(points=[(x0, h), (x0, y0), (xr, y0), (xr, h)], kn=args.stiffness,
                           name="lower")
    flange = td.SegmentWall(points=[(xr, h), (xr + reach, h)], kn=args.stiffness, name="flange")
    frame_left = td.SegmentWall(points=[(x0 - reach, h + gap), (x0, h + gap), (x0, box[1] - d)],
                                kn=args.stiffness, name="frame left")
    frame_right = td.SegmentWall(points=[(xr, h + gap), (xr, box[1] - d)], kn=args.stiffness,
                                 name="frame right")
    walls = [lower, flange, frame_left, frame_right, cap(args, x0, length, reach, top, 0.05)]
    desc = scene(args, box, radii, settled, walls, friction=args.friction)

    # 2. shear
    step = 0.002 * length
    samples = args.samples or max(10, int(round(travel / step)))
    rho_sigma = math.sqrt(args.stress / DENSITY)
    inertial = args.speed / (10.0 * d) * d / rho_sigma
    published = MU_MIN + B_SLOPE * inertial
    rows = []
    with td.Simulation(desc, adapt_dt=True) as sim:
        sim.set_local_damping(0.0)
        sim.run_until(unbalanced=args.settle, duration=0.5, check_interval=500)
        sim.set_segment_motion(velocity=[[0, 0], [0, 0], [args.speed, 0], [args.speed, 0], [0, 0]])
        start = sim.wall_loads().segment_walls.pivot
        for _ in range(samples):
            sim.run(duration=travel / args.speed / samples)
            loads = sim.wall_loads().segment_walls
            f = loads.force     # of the discs on each wall
            overlap = length - float(loads.pivot[2, 0] - start[2, 0])   # L - delta
            rows.append((-(f[2, 0] + f[3, 0]) / overlap, (f[4, 1] + f[1, 1]) / overlap,
                         f[4, 1] / length, (f[0, 0] + f[1, 0]) / overlap,
                         float(loads.pivot[4, 1] - start[4, 1])))
        displacement = np.arange(1, samples + 1) * travel / samples
        position = sim.bodies().position
        steps = sim.step_count
        snapshot = td.snapshot_of(sim, caption=f"displacement {travel * 1e3:.3g} mm") if args.out else None
    data = np.array(rows)
    tau, sigma, cap_stress, lower_tau, rise = data.T
    ratio = tau / sigma
    late = displacement >= (1.0 - args.residual) * travel
    residual = float(ratio[late].mean())
    peak = int(np.argmax(ratio))
    print(f"sheared {travel * 1e3:.3g} mm ({100 * travel / length:.3g} % of L = {length * 1e3:.4g} "
          f"mm) at {args.speed:g} m/s in {steps} steps; inertial number I = {inertial:.3g}")
    print(" displacement [mm]   tau [kPa]   sigma [kPa]   tau/sigma   cap rise [mm]")
    for k in range(0, samples, max(1, samples // 10)):
        print(f" {displacement[k] * 1e3:17.3f} {tau[k] / 1e3:11.4g} {sigma[k] / 1e3:13.4g} "
              f"{ratio[k]:11.4f} {rise[k] * 1e3:15.4f}")
    print(f"peak tau/sigma {ratio[peak]:.4f} at {displacement[peak] * 1e3:.3g} mm; residual "
          f"(last {100 * args.residual:.3g} %) {residual:.4f}; da Cruz et al. 2005 at this I: "
          f"{MU_MIN:g} + {B_SLOPE:g} x {inertial:.3g} = {published:.4f}")
    ok = report_check("cap holds the normal stress [Pa]", float(cap_stress.mean()), args.stress, 0.01)
    imbalance = abs(float((tau - lower_tau).mean())) / abs(float(tau.mean()))
    ok &= report_check("frame and lower half: horizontal forces balance (share of tau)",
                       imbalance, 0.0, 0.05, "at-most")
    x, y = position[:, 0], position[:, 1]
    inside = np.isfinite(x) & np.isfinite(y) & (x > x0) & (x < xr + travel) & (y > y0) & (y < top + d)
    ok &= report_check("discs in the box", int(inside.sum()), len(radii), 0.0)
    difference = report_compare("residual tau/sigma with da Cruz et al. 2005 mu(I)", residual,
                                published,
                                "a direct shear box, not their plane shear cell")
    if snapshot is not None:
        td.write_png(args.out, td.render_frame(snapshot, height=400))
        print(f"wrote {args.out}")
    result = dict(discs=int(len(radii)), mass=float(mass.sum()), length=length, sample_height=sample_h,
                  stress=args.stress, speed=args.speed, inertial_number=inertial,
                  displacement=displacement.tolist(), tau=tau.tolist(), sigma=sigma.tolist(),
                  cap_stress=cap_stress.tolist(),
                  cap_rise=rise.tolist(), peak_ratio=float(ratio[peak]), residual_ratio=residual,
                  published=published, difference=difference,
                  ok=bool(ok))
    return finish(args.json, result, ok, started)


if __name__ == "__main__":
    sys.exit(main())
