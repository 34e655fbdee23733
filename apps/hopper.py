"""A flat-bottomed silo (hopper) discharging discs: the mass flow rate against the 2D Beverloo law.

The silo is two open polylines of segment walls (``td.SegmentWall``, with friction and ks > 0):
a vertical side wall and a floor each, the floors leaving a centred outlet of width D. A
frictionless gate segment just below the floor closes the outlet. Discs of random radii fill the
silo from a loose lattice and settle under gravity; the silo stands in the box (the box is the
domain), high enough that the discharged discs pile up on the box floor well below the outlet.

1. Fill and settle, once, on a closed floor: local damping 0.7 until the unbalanced-force ratio
   (``Simulation.run_until``) is below ``--settle-unbalanced``. Check: the segment walls carry
   the bed's weight (hydrostatics). The bulk areal density rho_b = phi rho_s [kg/m^2 per m of
   thickness] is measured there: phi = the area fraction the discs cover in a central window
   (the middle half of the width, the middle half of the bed height), on a grid of points d/20
   apart.
2. For each outlet width D (``--outlets``, in mean disc diameters d): the settled bed in the
   silo with that outlet, closed by the gate; no local damping (it would slow the free fall
   below the outlet), only the contacts' dashpots (``--restitution``, default 0.5) and
   friction take energy out; the bed comes back to rest on the gate (the scene is built anew
   from the settled positions, so the shear springs start unloaded: ``run_until`` to
   ``--rest-unbalanced``, at most ``--rest`` s)
   (``--rest``), then the gate slides away sideways (``Simulation.set_segment_motion``) and the
   discs flow out. The discharged mass m(t) (bodies whose centre is one largest radius below
   the floor, or beside the silo: discs bounce off the catch pile) is sampled every
   ``--sample`` s until ``--stop`` of the bed has left or the flow stops (a jam: no disc leaves
   for ``--jam-time`` s).

The mass flow rate W [kg/s per m] is the least-squares slope of m(t) over the steady part, where
m is between ``--window`` (default 15 % and 55 %) of the bed mass. The 2D Beverloo form
W = C rho_b sqrt(g) (D - k d)^(3/2) (exponent 3/2 in 2D) is fitted to the measured W of every
outlet that did not jam, with d the mean disc diameter, by the linear least-squares fit of
W^(2/3) = (C rho_b sqrt(g))^(2/3) (D - k d) against D: the fitted C and k are reported as they
come (nothing is tuned), with measured against fitted W. Two outlets give an exact fit (no
residual); three or more show the scatter.

Per outlet checks: discs out (in the box, not in the silo) + discs in (in the silo: above the
floor, between its side walls) = discs total (no disc lost through a wall or out of the box,
none non-finite); the flow rate is positive. The hopper is small by
default and ``--quick`` smaller still (a silo only a few outlet widths wide, for the tests): its
C and k are those of that silo, not of a wide one.

Writes a GIF of one discharge with force chains (disc-disc and disc-wall) (``--out``) and, with
``--json``, the results as JSON.

    python apps/hopper.py --quick --out /tmp/hopper.gif
"""
from __future__ import annotations

import argparse
import itertools
import math
import sys
import time

import numpy as np
from _common import DENSITY, G, add_contact_flags, add_output_flags, check_outputs, finish, positive, report_check

import taichidem as td

REPOSE = math.radians(20.0)  # a low angle of repose of discs: sizes the catch pile below


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hopper.py",
        description="Discharge of discs from a flat-bottomed silo of segment walls for several "
                    "outlet widths; fits the 2D Beverloo law W = C rho_b sqrt(g) (D - k d)^1.5 "
                    "and reports C and k.")
    p.add_argument("--quick", action="store_true",
                   help="a small silo (120 mm) and two outlet widths (7 and 10 d), 5 GIF frames: "
                        "finishes in seconds (for the tests)")
    p.add_argument("--small", action="store_true", help="the same as --quick")
    p.add_argument("--radius", type=positive, default=0.004,
                   help="largest disc radius [m]; radii are drawn uniformly in [0.75, 1] x this "
                        "(default 0.004, mean diameter d = 7 mm)")
    p.add_argument("--silo-width", type=positive, default=None,
                   help="inner width of the silo [m] (default 0.2, or 0.12 with --quick)")
    p.add_argument("--bed-height", type=positive, default=None,
                   help="height of the settled bed [m], about (default: the silo width)")
    p.add_argument("--outlets", type=positive, nargs="+", default=None, metavar="D_OVER_d",
                   help="outlet widths in mean disc diameters (default 6 8 10 12, or 7 10 with "
                        "--quick)")
    add_contact_flags(p, walls="silo wall and floor", wall_friction=0.5)
    p.add_argument("--settle-unbalanced", type=positive, default=1.0e-3,
                   help="the bed is settled at this unbalanced-force ratio (default 1e-3)")
    p.add_argument("--settle-time", type=positive, default=5.0,
                   help="longest settling time [s] (default 5)")
    p.add_argument("--rest-unbalanced", type=positive, default=1.0e-2,
                   help="the gate opens once the bed in the silo with its outlet is back at "
                        "this unbalanced-force ratio (default 1e-2) ...")
    p.add_argument("--rest", type=positive, default=0.5,
                   help="... or after this long with the gate closed [s] (default 0.5)")
    p.add_argument("--gate-speed", type=positive, default=2.0,
                   help="speed at which the gate slides open [m/s] (default 2)")
    p.add_argument("--sample", type=positive, default=0.005,
                   help="sampling interval of the discharged mass [s] (default 0.005)")
    p.add_argument("--window", type=float, nargs=2, default=(0.15, 0.55), metavar=("LO", "HI"),
                   help="steady part: discharged mass between LO and HI x the bed mass "
                        "(default 0.15 0.55)")
    p.add_argument("--stop", type=float, default=0.6,
                   help="stop a discharge once this fraction of the bed has left (default 0.6)")
    p.add_argument("--jam-time", type=positive, default=0.3,
                   help="a jam: no disc leaves for this long after the opening [s] (default 0.3)")
    p.add_argument("--max-time", type=positive, default=6.0,
                   help="longest discharge [s] (default 6)")
    p.add_argument("--gif-outlet", type=int, default=None,
                   help="which outlet's discharge the GIF shows, an index into --outlets "
                        "(default the middle one)")
    add_output_flags(p, gif="hopper.gif", what="one discharge", small="--quick", small_frames=5)
    return p


class Geometry:
    """Where everything is [m]: the silo's inner walls x_left, x_right, its floor y0 and top,
    the box around it, the gate's drop below the floor."""

    def __init__(self, args, silo_width, bed_height, lattice_top, outlet_max):
        d = 1.75 * args.radius
        # the pile of the discharged discs (up to --stop of the bed) must stay below the outlet
        pile_area = args.stop * silo_width * bed_height
        pile = math.sqrt(pile_area * math.tan(REPOSE))
        self.box_width = max(silo_width + 8 * d, 2.0 * pile / math.tan(REPOSE))
        self.x_centre = 0.5 * self.box_width
        self.x_left = self.x_centre - 0.5 * silo_width
        self.x_right = self.x_centre + 0.5 * silo_width
        self.y0 = pile + 2.0 * outlet_max + 2.0 * d
        self.top = self.y0 + lattice_top + 2.0 * args.radius
        self.box_height = self.top + 2.0 * args.radius
        self.gate_drop = 0.2 * 0.75 * args.radius   # a fifth of the smallest radius

    def walls(self, args, outlet=None):
        """Segment walls: a closed floor (outlet None), or the two sides with an outlet of width
        ``outlet`` and the gate below it."""
        kn = args.stiffness
        common = dict(kn=kn, ks=kn, friction=args.wall_friction)
        xl, xr, y0, top, xc = self.x_left, self.x_right, self.y0, self.top, self.x_centre
        if outlet is None:
            return [td.SegmentWall(points=[(xl, top), (xl, y0), (xr, y0), (xr, top)], name="silo",
                                   **common)]
        half = 0.5 * outlet
        reach = 2.0 * args.radius
        y_gate = y0 - self.gate_drop
        gate = [(xc - half - reach, y_gate), (xc + half + reach, y_gate)]
        return [td.SegmentWall(points=[(xl, top), (xl, y0), (xc - half, y0)], name="left",
                               **common),
                td.SegmentWall(points=[(xc + half, y0), (xr, y0), (xr, top)], name="right",
                               **common),
                td.SegmentWall(points=gate, kn=kn, ks=0.0, friction=0.0, name="gate")]


def lattice(args, silo_width, bed_height, rng):
    """Disc radii and centres on a loose lattice (pitch 2.1 largest radii, no overlap) in the
    silo, relative to its floor's left end, row by row until their area is 0.82 x the bed's."""
    r_max = args.radius
    pitch = 2.1 * r_max
    columns = int((silo_width - 0.2 * r_max) / pitch)
    target = 0.82 * silo_width * bed_height
    radii, centres, area, j = [], [], 0.0, 0
    while area < target:
        for i in range(columns):
            r = r_max * float(rng.uniform(0.75, 1.0))
            x = (i + 0.5) * pitch + 0.1 * r_max + float(rng.uniform(-0.02, 0.02)) * pitch
            radii.append(r)
            centres.append((x, (j + 0.5) * pitch + 0.05 * r_max))
            area += math.pi * r * r
            if area >= target:
                break
        j += 1
    return np.array(radii), np.array(centres), (j + 0.5) * pitch


def scene(args, geometry, radii, positions, walls, local_damping):
    """The discs in the box with the segment walls; local damping compiled in always (so the
    settling and the undamped discharges share one compiled kind)."""
    kn = args.stiffness
    material = td.Material(density=DENSITY, kn=kn, ks=kn, friction=args.friction,
                           restitution=args.restitution)
    builder = td.WorldBuilder(materials=[material],
                              walls=td.box_walls(geometry.box_width, geometry.box_height,
                                                 kn_lateral=kn, kn_platen=kn))
    for r, p in zip(radii, positions):
        builder.add_disc(radius=float(r), position=(float(p[0]), float(p[1])))
    return builder.finalize(gravity=(0.0, -G), local_damping=local_damping,
                            segment_walls=walls, effects={"local_damping": True})


def bed_top(positions, radii, geometry, d):
    """Mean height of the bed's surface: the top-most disc top in bins 2 d wide across the silo
    (a bin of a disc diameter from each wall left out)."""
    edges = np.arange(geometry.x_left + d, geometry.x_right - d + 1e-12, 2 * d)
    tops = []
    for a, b in itertools.pairwise(edges):
        sel = (positions[:, 0] >= a) & (positions[:, 0] < b)
        if sel.any():
            tops.append(float(np.max(positions[sel, 1] + radii[sel])))
    return float(np.mean(tops))


def solid_fraction(positions, radii, window, step):
    """Area fraction of the rectangle ``window`` = (x0, x1, y0, y1) [m] covered by the discs,
    counted on a grid of points ``step`` [m] apart (the discs' own area in the window, not the
    area of the discs whose centres lie in it)."""
    x0, x1, y0, y1 = window
    gx = np.arange(x0 + 0.5 * step, x1, step)
    gy = np.arange(y0 + 0.5 * step, y1, step)
    points = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
    r_max = float(radii.max())
    near = ((positions[:, 0] > x0 - r_max) & (positions[:, 0] < x1 + r_max)
            & (positions[:, 1] > y0 - r_max) & (positions[:, 1] < y1 + r_max))
    c, r2 = positions[near], radii[near] ** 2
    covered = np.zeros(len(points), bool)
    for k in range(0, len(points), 4096):
        d2 = ((points[k:k + 4096, None, :] - c[None]) ** 2).sum(-1)
        covered[k:k + 4096] = np.any(d2 <= r2[None], axis=1)
    return float(covered.mean())


def discharge(args, geometry, radii, settled, outlet, mass, frames, gif_path, height_px):
    """One discharge through an outlet of width ``outlet`` [m]; returns its samples and counts."""
    desc = scene(args, geometry, radii, settled, geometry.walls(args, outlet), 0.0)
    total = float(mass.sum())
    below = geometry.y0 - args.radius
    gate_travel = outlet + 4.0 * args.radius + 1.75 * args.radius  # clear of the outlet by d
    open_time = gate_travel / args.gate_speed
    view = (0.0, geometry.box_width, 0.0, geometry.box_height)
    times, out = [], []
    gif = td.GifWriter(gif_path, fps=args.fps) if gif_path else None
    force_scale = None
    with td.Simulation(desc, adapt_dt=True) as sim:
        sim.run_until(unbalanced=args.rest_unbalanced, duration=args.rest, check_interval=200)
        rest_ratio, rest_time = sim.unbalanced_ratio(), sim.time
        t_open = sim.time
        sim.set_segment_motion(velocity=[[0.0, 0.0], [0.0, 0.0], [args.gate_speed, 0.0]])
        gate_moving, last_change, last_out, next_frame = True, t_open, 0.0, 0
        while True:
            t = sim.time - t_open
            if gate_moving and t >= open_time - 0.5 * sim.dt:
                sim.set_segment_motion(velocity=np.zeros((3, 2)))
                gate_moving = False
            x, y = sim.bodies().position.T
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
                raise FloatingPointError("the simulation blew up (non-finite positions)")
            # out: below the floor, or beside the silo (a disc bounced off the catch pile)
            m_out = float(mass[(y < below) | (x <= geometry.x_left)
                               | (x >= geometry.x_right)].sum())
            times.append(t)
            out.append(m_out)
            if m_out > last_out:
                last_change, last_out = sim.time, m_out
            jammed = not gate_moving and sim.time - last_change >= args.jam_time
            done = m_out >= args.stop * total or jammed or t >= args.max_time
            if gif is not None and next_frame < frames:
                # frames at equal steps of the discharged mass, the first at the opening
                share = next_frame / max(1, frames - 1)
                due = next_frame == 0 or m_out >= args.stop * total * share
                if due or done:
                    snap = td.snapshot_of(sim, caption=f"D = {outlet * 1e3:.1f} mm, t = {t:.2f} s, "
                                                       f"{100 * m_out / total:.0f} % out")
                    if force_scale is None:
                        force_scale = snap.max_chain_force or 1.0
                    gif.append(td.render_frame(snap, height=height_px, view=view,
                                               force_scale=force_scale))
                    next_frame += 1
            if done:
                break
            sim.run(duration=min(args.sample, open_time - t) if gate_moving and t < open_time
                    else args.sample)
        position = sim.bodies().position
        steps = sim.step_count
    if gif is not None:
        gif.close()
    x, y = position[:, 0], position[:, 1]
    inside_box = (np.isfinite(x) & np.isfinite(y) & (x >= 0) & (x <= geometry.box_width)
                  & (y >= 0) & (y <= geometry.box_height))
    silo = (y >= geometry.y0) & (x > geometry.x_left) & (x < geometry.x_right)
    n_in = int(np.sum(inside_box & silo))
    n_out = int(np.sum(inside_box & ~silo))
    return dict(times=np.array(times), out=np.array(out), jammed=bool(jammed), n_out=n_out,
                n_in=n_in, steps=steps, frames=gif.frame_count if gif is not None else 0,
                rest_ratio=rest_ratio, rest_time=rest_time)


def flow_rate(times, out, total, window):
    """Least-squares slope [kg/s per m] of the discharged mass over the steady part and its
    standard error, and the number of samples used; None where under 4 samples lie in it."""
    lo, hi = window
    sel = (out >= lo * total) & (out <= hi * total)
    if sel.sum() < 4:
        return None, None, int(sel.sum())
    t, m = times[sel], out[sel]
    A = np.column_stack([t, np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(A, m, rcond=None)
    resid = m - A @ coef
    dof = max(1, len(t) - 2)
    err = math.sqrt(float(resid @ resid) / dof / float(((t - t.mean()) ** 2).sum()))
    return float(coef[0]), err, int(sel.sum())


def beverloo_fit(D, W, rho_b, d):
    """C and k of W = C rho_b sqrt(g) (D - k d)^1.5 from the linear least-squares fit of W^(2/3)
    against D (module docstring)."""
    slope, intercept = np.polyfit(np.asarray(D), np.asarray(W) ** (2.0 / 3.0), 1)
    if slope <= 0:
        return None, None
    return float(slope ** 1.5 / (rho_b * math.sqrt(G))), float(-intercept / slope / d)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_outputs(parser, out=args.out, json=args.json)
    quick = args.quick or args.small
    silo_width = args.silo_width or (0.12 if quick else 0.2)
    bed_height = args.bed_height or silo_width
    ratios = list(args.outlets or ((7.0, 10.0) if quick else (6.0, 8.0, 10.0, 12.0)))
    frames = args.frames or (5 if quick else 30)
    height_px = args.height or (300 if quick else 500)
    d_nominal = 1.75 * args.radius
    lo, hi = args.window
    if height_px < 100:
        parser.error("--height must be >= 100 px")
    if not 0 <= lo < hi <= args.stop <= 0.95:
        parser.error("--window LO HI and --stop need 0 <= LO < HI <= STOP <= 0.95")
    if min(ratios) < 2:
        parser.error("--outlets must be >= 2 disc diameters (narrower ones jam at once)")
    if max(ratios) * d_nominal > silo_width - 4 * d_nominal:
        parser.error(f"--outlets {max(ratios):g} d is too wide for a {silo_width:g} m silo")
    gif_index = args.gif_outlet if args.gif_outlet is not None else len(ratios) // 2
    if not 0 <= gif_index < len(ratios):
        parser.error(f"--gif-outlet must be in [0, {len(ratios) - 1}]")
    started = time.perf_counter()
    td.init()
    rng = np.random.default_rng(args.seed)
    radii, offsets, lattice_top = lattice(args, silo_width, bed_height, rng)
    d = float(np.mean(2.0 * radii))                         # the mean disc diameter [m]
    outlets = [q * d for q in ratios]
    geometry = Geometry(args, silo_width, bed_height, lattice_top, max(outlets))
    start = offsets + [geometry.x_left, geometry.y0]
    mass = DENSITY * math.pi * radii ** 2                    # [kg per m]
    total = float(mass.sum())
    weight = total * G
    try:
        desc = scene(args, geometry, radii, start, geometry.walls(args), 0.7)
    except ValueError as exc:   # a scene the flags describe that the builder refuses
        parser.error(str(exc))

    # 1. fill and settle on a closed floor
    with td.Simulation(desc, adapt_dt=True) as sim:
        print("effects:", ", ".join(sim.effects.names_on()))
        print(f"silo {silo_width:g} m wide, {len(radii)} discs of mean diameter d = {d * 1e3:.3g} "
              f"mm, bed mass {total:.4g} kg/m, weight {weight:.6g} N/m; box "
              f"{geometry.box_width:.3g} x {geometry.box_height:.3g} m, floor at "
              f"y = {geometry.y0:.3g} m")
        why = sim.run_until(unbalanced=args.settle_unbalanced, duration=args.settle_time,
                            check_interval=500)
        ratio = sim.unbalanced_ratio()
        carried = -float(sim.wall_loads().segment_walls.force[:, 1].sum())
        settled = sim.bodies().position
        print(f"settle: stopped by {why} at t = {sim.time:.3f} s ({sim.step_count} steps), "
              f"unbalanced ratio {ratio:.3g}")
    if not np.all(np.isfinite(settled)):
        print("the simulation blew up while settling (non-finite positions)")
        return 1
    ok = report_check("settled bed: segment walls carry its weight [N/m]", carried, weight, 0.01)
    ok &= why == "unbalanced"
    top = bed_top(settled, radii, geometry, d)
    height = top - geometry.y0
    wx = (geometry.x_centre - 0.25 * silo_width, geometry.x_centre + 0.25 * silo_width)
    wy = (geometry.y0 + 0.25 * height, geometry.y0 + 0.75 * height)
    phi = solid_fraction(settled, radii, (*wx, *wy), d / 20.0)
    rho_b = phi * DENSITY
    print(f"bed: height {height:.4g} m, solid fraction phi = {phi:.4f} (disc area in the central "
          f"window {1e3 * (wx[1] - wx[0]):.3g} x {1e3 * (wy[1] - wy[0]):.3g} mm), bulk density "
          f"rho_b = {rho_b:.5g} kg/m^2 (per m), M / (width x height) = "
          f"{total / (silo_width * height):.5g} kg/m^2")

    # 2. the discharges
    results = []
    for k, (q, outlet) in enumerate(zip(ratios, outlets)):
        try:
            run = discharge(args, geometry, radii, settled, outlet, mass, frames,
                            args.out if k == gif_index else None, height_px)
        except FloatingPointError as exc:
            print(str(exc))
            return 1
        w, err, used = flow_rate(run["times"], run["out"], total, (lo, hi))
        frac = float(run["out"][-1] / total)
        state = "JAMMED" if run["jammed"] else "flowed"
        rate = f"W = {w:.5g} +- {err:.2g} kg/(s m) from {used} samples" if w is not None else \
            "no steady part"
        print(f"outlet D = {q:g} d = {outlet * 1e3:.2f} mm: opened after {run['rest_time']:.3f} s "
              f"at unbalanced ratio {run['rest_ratio']:.3g}; {state}, {100 * frac:.1f} % out after "
              f"{run['times'][-1]:.3f} s ({run['steps']} steps); {rate}")
        if run["frames"]:
            print(f"wrote {args.out} ({run['frames']} frames, D = {q:g} d)")
        ok &= report_check(f"D = {q:g} d: discs out + discs in = discs total",
                           run["n_out"] + run["n_in"], len(radii), 0.0)
        ok &= report_check(f"D = {q:g} d: flow rate [kg/(s m)]",
                           w if w is not None else 0.0, 0.0, 0.0, "at-least") and \
            w is not None and w > 0
        results.append(dict(outlet_d=q, outlet=outlet, flow_rate=w, flow_rate_error=err,
                            samples=used, fraction_out=frac, jammed=run["jammed"],
                            discs_out=run["n_out"], discs_in=run["n_in"],
                            discs_total=int(len(radii)), duration=float(run["times"][-1])))

    flowed = [r for r in results if r["flow_rate"] is not None and not r["jammed"]]
    C = kfit = None
    if len(flowed) >= 2:
        C, kfit = beverloo_fit([r["outlet"] for r in flowed], [r["flow_rate"] for r in flowed],
                               rho_b, d)
    if C is not None:
        print(f"Beverloo 2D fit over {len(flowed)} outlets: W = C rho_b sqrt(g) (D - k d)^1.5 "
              f"with C = {C:.4g}, k = {kfit:.4g} (rho_b = {rho_b:.5g} kg/m^2, d = {d * 1e3:.4g} mm)"
              + ("; two outlets: an exact fit" if len(flowed) == 2 else ""))
        for r in flowed:
            gap = r["outlet"] - kfit * d
            fit = C * rho_b * math.sqrt(G) * gap ** 1.5 if gap > 0 else 0.0
            r["flow_rate_fit"] = fit
            print(f"  D = {r['outlet_d']:5g} d: measured W = {r['flow_rate']:.5g}, fitted "
                  f"{fit:.5g} kg/(s m) ({100 * (r['flow_rate'] - fit) / r['flow_rate']:+.2f} %)")
    else:
        print(f"Beverloo fit: needs two outlets that flowed, got {len(flowed)}")
    if args.json:
        out = dict(silo_width=silo_width, bed_height=height, discs=int(len(radii)), bed_mass=total,
                   mean_diameter=d, phi=phi, rho_b=rho_b, settled_by=why,
                   settle_weight_carried=carried, weight=weight, outlets=results,
                   beverloo=dict(C=C, k=kfit, outlets=len(flowed)), ok=bool(ok))
    return finish(args.json, out if args.json else {}, ok, started)


if __name__ == "__main__":
    sys.exit(main())
