"""A rotating drum: the dynamic angle of repose of a bed of polygon clumps (or discs).

A drum of radius R (a closed polygon of segment walls, ``td.SegmentWall``, with friction and
ks > 0) turns counter-clockwise at a constant omega about its centre; it is filled to
``--fill`` of its area with random convex polygons (``td.make_particle``: the paper's Eq. 1-3
polygons meshed into discs, each a rigid clump) or with discs. Gravity, disc-disc friction,
wall friction and the normal dashpots of a restitution e (``--restitution``, default 0.5) act;
there is no local damping (it would slow the flowing layer's free motion). The bed starts on a
loose lattice in the lower half, falls, is carried up the rising (right) side and flows down
its free surface.

1. Warm-up: ``--warmup`` turns (default 0.25) to reach the steady regime.
2. Measurement: ``--measure`` turns (default 0.5), sampled every ``--sample`` seconds.

The dynamic angle of repose (the measurement), per sample: the free surface is the top-most
disc top y + r in each of several x-bins across the middle of the drum (|x - x_c| <= R / 2,
bins at least 1.5 mean disc diameters wide), counting only discs of bodies in contact (so a
grain in flight is not surface); a least-squares line through these points gives the slope,
angle = atan(slope) (positive: the surface rises towards the side the drum carries the bed
up). Reported: the mean over the samples, their standard deviation (the bed avalanches, so
single samples scatter), the means of the two halves of the window (steady if close), and, as
a cross-check, the angle of the bed's principal axis (the major axis of its mass distribution,
parallel to the surface chord for a fill below one half). The rotation is given as omega and
the Froude number Fr = omega^2 R / g (rolling regime about 1e-4 to 1e-2, cascading to 0.1).

The physical checks (per metre of thickness, docs/physics.md "Units and signs"):

- angular momentum balance about the drum's axis: the mean torque of the bed on the drum
  (``Simulation.wall_loads().segment_walls.torque``, sampled) equals the mean gravity moment of the bed
  about the axis, -M g (x_G - x_c), minus the bed's rate of change of angular momentum over the
  window (dL/dt, small in the steady regime), within ``--torque-tolerance`` (default 10 %: the
  torque is sampled, not integrated, and the contact forces ring);
- the bed stays in the drum: no disc touches the box walls at any sample.

Writes a GIF of the measurement window with force chains (disc-disc and disc-wall) (``--out``)
and, with ``--json``, the results as JSON.

    python apps/drum.py --small --out /tmp/drum.gif
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from _common import G, add_contact_flags, add_output_flags, check_outputs, finish, positive, report_check

import taichidem as td


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="drum.py",
        description="A rotating drum of segment walls partly filled with polygon clumps or discs; "
                    "measures the dynamic angle of repose and checks the drum's torque against "
                    "the bed's gravity moment.")
    p.add_argument("--small", action="store_true",
                   help="a small drum (R = 50 mm) of discs at Fr = 0.02 with 6 GIF frames, "
                        "finishes in seconds")
    p.add_argument("--drum-radius", type=positive, default=None,
                   help="drum radius R [m] (default 0.1, or 0.05 with --small)")
    p.add_argument("--shape", choices=("polygons", "discs"), default=None,
                   help="particles: random convex polygon clumps or discs (default polygons, or "
                        "discs with --small)")
    p.add_argument("--radius", type=positive, default=0.004,
                   help="largest particle radius [m] (circumscribed for polygons); radii are "
                        "drawn in [0.75, 1] x this (default 0.004)")
    p.add_argument("--edges", type=int, nargs=2, default=(5, 7), metavar=("MIN", "MAX"),
                   help="polygon edge counts drawn uniformly in [MIN, MAX] (default 5 7)")
    p.add_argument("--element-size", type=positive, default=None,
                   help="target mesh element size h of the clumps [m] (default: --radius, a "
                        "coarse mesh of a few discs per polygon)")
    p.add_argument("--fill", type=positive, default=0.4,
                   help="solid area of the particles / (0.8 x drum area): about the fraction of "
                        "the drum the bed fills (default 0.4)")
    p.add_argument("--froude", type=positive, default=None,
                   help="Froude number Fr = omega^2 R / g that sets omega (default 0.01, or "
                        "0.02 with --small)")
    p.add_argument("--omega", type=float, default=None,
                   help="drum spin [rad/s], counter-clockwise positive (overrides --froude)")
    p.add_argument("--segments", type=int, default=None,
                   help="segments of the drum polygon (default: segments about 2.5 x --radius "
                        "long, at least 24)")
    add_contact_flags(p, walls="drum wall", wall_friction=0.8)
    p.add_argument("--warmup", type=positive, default=0.25,
                   help="drum turns before the measurement (default 0.25)")
    p.add_argument("--measure", type=positive, default=None,
                   help="drum turns of the measurement window (default 0.5, or 0.4 with --small)")
    p.add_argument("--sample", type=positive, default=0.005,
                   help="sampling interval in the measurement window [s] (default 0.005)")
    p.add_argument("--torque-tolerance", type=positive, default=0.1,
                   help="relative tolerance of the torque balance (default 0.1)")
    add_output_flags(p, gif="drum.gif", what="the measurement window", small="--small", small_frames=6)
    return p


def build_scene(args, drum_radius, shape, omega, segments):
    """The drum (centre c, a closed polygon of ``segments`` points on the circle of radius R)
    in a box just around it, and the particles on a loose lattice in its lower part (pitch one
    circumscribed diameter x 1.05: no overlap), added row by row from the bottom until their
    solid area reaches fill x 0.8 x pi R^2."""
    rng = np.random.default_rng(args.seed)
    r_max = args.radius
    kn = args.stiffness
    margin = 0.02 * drum_radius
    side = 2.0 * drum_radius + 2.0 * margin
    centre = np.array([drum_radius + margin, drum_radius + margin])
    angle = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    sin, cos = td.sincos(angle)          # the same bytes on every CPU (np.sin's depend on it)
    points = centre + drum_radius * np.column_stack([cos, sin])
    drum = td.SegmentWall(points=points, closed=True, kn=kn, ks=kn, friction=args.wall_friction,
                          spin=omega, pivot=tuple(centre), name="drum")
    material = td.Material(density=2650.0, kn=kn, ks=kn, friction=args.friction,
                           restitution=args.restitution)
    builder = td.WorldBuilder(materials=[material],
                              walls=td.box_walls(side, side, kn_lateral=kn, kn_platen=kn))
    lo, hi = sorted(args.edges)
    h = args.element_size or r_max
    target = args.fill * 0.8 * math.pi * drum_radius ** 2
    apothem = drum_radius * float(td.sincos(math.pi / segments)[1])
    pitch = 2.0 * r_max * 1.05
    area, y = 0.0, centre[1] - apothem + 0.5 * pitch
    while area < target:
        if y > centre[1] + 0.5 * drum_radius:
            raise ValueError(f"--fill {args.fill:g} does not fit the loose starting lattice in "
                             f"the drum; use a smaller --fill")
        half = math.sqrt(max(0.0, (apothem - 1.05 * r_max) ** 2 - (y - centre[1]) ** 2))
        for x in np.arange(centre[0] - half, centre[0] + half + 1e-12, pitch):
            if area >= target:
                break
            r = r_max * float(rng.uniform(0.75, 1.0))
            if shape == "polygons":
                clump = td.make_particle(int(rng.integers(lo, hi + 1)), r, rng, h)
                builder.add_clump(clump, position=(float(x), float(y)),
                                  angle=float(rng.uniform(0.0, 2.0 * math.pi)))
                area += clump.area
            else:
                builder.add_disc(radius=r, position=(float(x), float(y)))
                area += math.pi * r * r
        y += pitch
    return builder.finalize(gravity=(0.0, -G), segment_walls=[drum]), centre


def surface_angle(discs, in_contact, centre, drum_radius, bin_width, sense):
    """The free surface's angle [deg] by the least-squares line through the top-most disc top
    in each x-bin across the middle of the drum (module docstring); None if under 3 bins have
    a disc."""
    bins = max(4, int(drum_radius / bin_width))
    edges = np.linspace(centre[0] - 0.5 * drum_radius, centre[0] + 0.5 * drum_radius, bins + 1)
    x = discs.position[:, 0]
    top = np.where(in_contact, discs.position[:, 1] + discs.radius, -np.inf)
    which = np.digitize(x, edges) - 1
    xs, ys = [], []
    for j in range(bins):
        sel = np.flatnonzero((which == j) & np.isfinite(top))
        if len(sel):
            k = sel[np.argmax(top[sel])]
            xs.append(x[k])
            ys.append(top[k])
    if len(xs) < 3:
        return None
    slope = np.polyfit(xs, ys, 1)[0]
    return math.degrees(math.atan(sense * slope))


def axis_angle(bodies, mass, sense):
    """Angle [deg] of the major principal axis of the bed's mass distribution."""
    g = (mass[:, None] * bodies.position).sum(axis=0) / mass.sum()
    d = bodies.position - g
    cov = np.einsum("b,bi,bj->ij", mass, d, d)
    _, vec = np.linalg.eigh(cov)
    ax = vec[:, 1]
    return math.degrees(math.atan(sense * ax[1] / ax[0])) if ax[0] != 0 else 90.0


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_outputs(parser, out=args.out, json=args.json)
    drum_radius = args.drum_radius or (0.05 if args.small else 0.1)
    shape = args.shape or ("discs" if args.small else "polygons")
    froude = args.froude or (0.02 if args.small else 0.01)
    omega = args.omega if args.omega is not None else math.sqrt(froude * G / drum_radius)
    froude = omega ** 2 * drum_radius / G
    measure = args.measure or (0.4 if args.small else 0.5)
    frames = args.frames or (6 if args.small else 30)
    height_px = args.height or (300 if args.small else 500)
    segments = args.segments or max(24, int(2 * math.pi * drum_radius / (2.5 * args.radius)))
    if omega == 0 or not math.isfinite(omega):
        parser.error("--omega must be a finite non-zero spin [rad/s]")
    if height_px < 100:
        parser.error("--height must be >= 100 px")
    if min(args.edges) < 3:
        parser.error("--edges must be >= 3")
    if args.fill >= 0.6:
        parser.error("--fill must be < 0.6")
    if segments < 8:
        parser.error("--segments must be >= 8")
    if 2 * drum_radius * math.sin(math.pi / segments) < 2 * args.radius:
        parser.error(f"--segments {segments}: segments shorter than a particle diameter "
                     f"(segment walls need segments no shorter than about a disc diameter)")
    if drum_radius < 6 * args.radius:
        parser.error("--drum-radius must be at least 6 x --radius")
    started = time.perf_counter()
    td.init()
    try:
        desc, centre = build_scene(args, drum_radius, shape, omega, segments)
    except ValueError as exc:   # a scene the flags describe that the builder refuses
        parser.error(str(exc))
    mass = np.asarray(desc.body_mass)
    total = float(mass.sum())
    inertia = np.asarray(desc.body_inertia)
    d_mean = float(np.mean(2.0 * desc.disc_radius))
    bin_width = 1.5 * d_mean
    sense = 1.0 if omega > 0 else -1.0
    turn = 2.0 * math.pi / abs(omega)
    warmup, window = args.warmup * turn, measure * turn
    view = (centre[0] - 1.05 * drum_radius, centre[0] + 1.05 * drum_radius,
            centre[1] - 1.05 * drum_radius, centre[1] + 1.05 * drum_radius)

    # adapt_dt: the contact network stiffens as the bed forms, dt follows it
    with td.Simulation(desc, adapt_dt=True) as sim:
        print("effects:", ", ".join(sim.effects.names_on()))
        print(f"drum: R = {drum_radius:g} m, {segments} segments, omega = {omega:.4g} rad/s "
              f"({omega / (2 * math.pi) * 60:.3g} rpm), Froude number Fr = omega^2 R / g = "
              f"{froude:.3g}; {desc.body_count} {shape} of {desc.disc_count} discs, bed mass "
              f"{total:.4g} kg/m")
        print(f"warm-up {args.warmup:g} turns ({warmup:.3f} s), measurement {measure:g} turns "
              f"({window:.3f} s) sampled every {args.sample:g} s")
        sim.run(duration=warmup)
        if not math.isfinite(sim.energy().kinetic):
            print("the simulation blew up (non-finite kinetic energy)")
            return 1
        start = sim.time
        frame_times = start + np.linspace(0.0, window, frames)
        rows = []            # t, surface angle, axis angle, torque on drum, gravity moment, L
        box_touches = 0
        force_scale = None
        gif = td.GifWriter(args.out, fps=args.fps)
        next_frame = 0
        try:
            while True:
                t = sim.time
                bodies, discs, loads = sim.bodies(), sim.discs(), sim.wall_loads()
                if not np.all(np.isfinite(bodies.position)):
                    print("the simulation blew up (non-finite positions)")
                    return 1
                touching = np.zeros(desc.body_count, bool)
                c = sim.contacts()
                touching[c.body_i] = touching[c.body_j] = True
                touching[desc.disc_body[sim.wall_contacts().segment_walls.disc]] = True
                a_surface = surface_angle(discs, touching[desc.disc_body], centre, drum_radius,
                                          bin_width, sense)
                a_axis = axis_angle(bodies, mass, sense)
                arm = bodies.position - centre
                x_g = float((mass * bodies.position[:, 0]).sum() / total)
                moment = -total * G * (x_g - centre[0])
                ang_mom = float((mass * (arm[:, 0] * bodies.velocity[:, 1]
                                         - arm[:, 1] * bodies.velocity[:, 0])).sum()
                                + (inertia * bodies.spin).sum())
                rows.append((t - start, np.nan if a_surface is None else a_surface, a_axis,
                             float(loads.segment_walls.torque[0]), moment, ang_mom))
                box_touches += int(loads.contact_count[:4].sum())
                while next_frame < frames and t >= frame_times[next_frame] - 1e-9:
                    caption = (f"t = {t:.2f} s, {(t / turn):.2f} turns, surface "
                               + (f"{a_surface:.1f} deg" if a_surface is not None else "-"))
                    snap = td.snapshot_of(sim, caption=caption)
                    if force_scale is None:
                        force_scale = snap.max_chain_force or 1.0
                    gif.append(td.render_frame(snap, height=height_px, view=view,
                                               force_scale=force_scale))
                    next_frame += 1
                if t - start >= window - 1e-9:
                    break
                sim.run(duration=min(args.sample, window - (t - start)))
        finally:
            gif.close()
        print(f"wrote {args.out} ({gif.frame_count} frames)")
        steps, end_time = sim.step_count, sim.time
    rows = np.array(rows)
    surface = rows[:, 1][np.isfinite(rows[:, 1])]
    if len(surface) < 2:
        print("no free surface found (too few particles in the middle of the drum)")
        return 1
    half = len(rows) // 2
    first, second = np.nanmean(rows[:half, 1]), np.nanmean(rows[half:, 1])
    angle, spread = float(surface.mean()), float(surface.std())
    axis = float(rows[:, 2].mean())
    duration = float(rows[-1, 0] - rows[0, 0])
    torque = float(rows[:, 3].mean())
    moment = float(rows[:, 4].mean())
    dl_dt = float((rows[-1, 5] - rows[0, 5]) / duration)
    expected = moment - dl_dt
    print(f"dynamic angle of repose: {angle:.2f} deg (surface fit, mean of {len(surface)} samples, "
          f"std {spread:.2f} deg; first half {first:.2f}, second half {second:.2f} deg); "
          f"principal axis of the bed {axis:.2f} deg")
    print(f"torque of the bed on the drum {torque:.5g} N m/m (mean), gravity moment "
          f"-M g (x_G - x_c) {moment:.5g} N m/m, dL/dt {dl_dt:.3g} N m/m; drive power "
          f"{-torque * omega:.4g} W/m")
    print(f"end: t = {end_time:.3f} s, {steps} steps")
    ok = report_check("mean drum torque = gravity moment - dL/dt [N m/m]", torque, expected,
                      args.torque_tolerance)
    ok &= report_check("disc contacts with the box walls (samples summed)", box_touches, 0.0, 0.0,
                       "at-most")
    if args.json:
        result = dict(angle_deg=angle, angle_std_deg=spread, angle_first_half_deg=float(first),
                      angle_second_half_deg=float(second), axis_angle_deg=axis,
                      samples=int(len(surface)), omega=omega, froude=froude,
                      drum_radius=drum_radius, shape=shape, bodies=int(desc.body_count),
                      discs=int(desc.disc_count), bed_mass=total, torque=torque,
                      gravity_moment=moment, dl_dt=dl_dt, box_contacts=box_touches,
                      window_s=duration, ok=bool(ok))
    return finish(args.json, result if args.json else {}, ok, started)


if __name__ == "__main__":
    sys.exit(main())
