"""Dense flow of discs down a rough inclined chute: the inertial number against mu(I).

The chute is a rough base, a row of held discs (``add_disc(kinematic=True)``) touching each
other along y = 0, tilted by putting gravity at ``--angle`` to the base: g = |g| (sin theta,
-cos theta). A back wall (the box's left wall) closes the upper end. An inlet (``td.Inlet``)
pours discs of radii uniform in [0.8, 1.2] x ``--radius`` (+-20 %, as da Cruz et al.) at
``--rate`` discs per second just above the flow at the upper end; an outlet (``td.Outlet``)
takes out what falls past the lower end, and counts it. Contacts: friction ``--friction``
(default 0.4, as da Cruz et al.), the dashpots of ``--restitution``; no local damping.

After ``--develop`` s the flow is measured for ``--measure`` s, every ``--sample`` s, in a
window around the middle of the chute: the mass-weighted velocity profile u(y) in bins one mean
diameter d thick, the hydrostatic normal stress sigma_yy(y) = g cos(theta) x (mass above y) /
window width, and the window's stress tensor (``td.stress``, Love-Weber with the kinetic part).
The inertial number I(y) = (du/dy) d / sqrt(sigma_yy / rho_s) is averaged over the bulk: bins
from 3 d above the base to 3 d below the surface (the surface at twice the mass-weighted mean
height).

Checks (known answers of a steady uniform flow): the window's shear to normal stress ratio
-sigma_xy / sigma_yy equals tan(theta) within 10 % (20 % with ``--small``, whose short window
scattered 0.339-0.405 over runs; momentum balance down the slope: the base carries the
weight's component along it); the outflow rate equals the inflow rate within 10 %
over the measurement (nothing piles up or drains); no disc fell through the base (below its
centre line upstream of its end) or left the box.

Compared (printed, not checked): the bulk I with the one da Cruz, Emam, Prochnow, Roux &
Chevoir, Phys. Rev. E 72, 021309 (2005) give for mu = tan(theta): their plane shear of 2D discs
(friction 0.4, +-20 % polydispersity) fits mu(I) = mu_min + b I, mu_min = 0.26, b ~ 1.1, so
I = (tan(theta) - 0.26) / 1.1 (0.131 at 22 degrees). A short chute fed at one end is not their
periodic plane shear (the flow still develops along it, the base and the surface bound a thin
layer); the comparison says how far this flow is from the law. Nothing is tuned to it.
Measured (seed 1, AMD EPYC): the default chute (80 d, 2500 discs/s asked, 2172 placed) flows
11.1 d deep with -sigma_xy / sigma_yy = 0.396 (tan 22 deg = 0.404) and a bulk I of 0.195 against
0.131 (+48.7 %; seeds 2 and 3: 0.190 and 0.193, +44.7 % and +47.5 %, stress ratios 0.423 and
0.405); ``--small`` 9.7 d deep, I = 0.203 (+55 %). So at mu = 0.404 this flow runs
faster than the law says: its mu(I) lies below da Cruz et al.'s. Not found out yet why; the
candidates are a layer only 10 d deep (thin flows near h_stop depart from a local mu(I); GDR
MiDi, Eur. Phys. J. E 14, 341, 2004), restitution 0.5, and I taken with sigma_yy.

    python apps/chute.py --small --out /tmp/chute.png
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
    G,
    check_outputs,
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
        prog="chute.py",
        description="Dense flow of discs down a rough inclined chute fed by an inlet; checks the "
                    "momentum balance and compares the bulk inertial number with da Cruz et al. "
                    "(2005)'s mu(I).")
    p.add_argument("--small", action="store_true",
                   help="a short chute (40 d) fed for 0.6 + 0.3 s: finishes in seconds (for the tests)")
    p.add_argument("--angle", type=positive, default=22.0,
                   help="chute angle theta [degrees], in (14.6, 40): above mu_min's angle (default 22)")
    p.add_argument("--radius", type=positive, default=0.001,
                   help="mean disc radius [m]; radii uniform in [0.8, 1.2] x this (default 0.001)")
    p.add_argument("--length", type=positive, default=None,
                   help="chute length in mean diameters (default 80, or 40 with --small)")
    p.add_argument("--rate", type=positive, default=None,
                   help="inflow [discs/s] (default 2500, or 1500 with --small)")
    p.add_argument("--friction", type=non_negative, default=0.4,
                   help="disc-disc and disc-base friction coefficient (default 0.4, as da Cruz et al.)")
    p.add_argument("--restitution", type=restitution, default=0.5,
                   help="restitution of the contacts' dashpots, in (0, 1] (default 0.5)")
    p.add_argument("--stiffness", type=positive, default=1.0e6,
                   help="kn = ks [N/m] (default 1e6: kn / (sigma_yy at the base x 1 m) ~ 2000)")
    p.add_argument("--develop", type=positive, default=None,
                   help="time for the flow to develop [s] (default 1.2, or 0.6 with --small)")
    p.add_argument("--measure", type=positive, default=None,
                   help="time over which the flow is measured [s] (default 0.6, or 0.3 with --small)")
    p.add_argument("--sample", type=positive, default=0.01, help="sampling interval [s] (default 0.01)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--out", default=None, help="PNG of the flow with force chains")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the results as JSON")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_outputs(parser, out=args.out, json=args.json)
    if not 14.6 < args.angle < 40.0:
        parser.error("--angle must be in (14.6, 40) degrees")
    d = 2.0 * args.radius
    length = (args.length or (40.0 if args.small else 80.0)) * d
    if length < 20 * d:
        parser.error("--length must be at least 20 mean diameters")
    rate = args.rate or (1500.0 if args.small else 2500.0)
    develop = args.develop or (0.6 if args.small else 1.2)
    measure = args.measure or (0.3 if args.small else 0.6)
    theta = math.radians(args.angle)
    started = time.perf_counter()
    td.init()

    x_end = length                              # the base runs from the back wall x = 0 to x_end
    box_w, box_h = x_end + 12 * d, 40 * d
    y0 = 12 * d                                 # the base's centre line
    kn = args.stiffness
    mat = td.Material(density=DENSITY, kn=kn, ks=kn, friction=args.friction,
                      restitution=args.restitution)
    builder = td.WorldBuilder(materials=[mat],
                              walls=td.box_walls(box_w, box_h, kn_lateral=kn, kn_platen=kn))
    r_base = args.radius
    for k in range(int(length / (2 * r_base)) + 1):
        builder.add_disc(radius=r_base, position=((2 * k + 1) * r_base, y0), kinematic=True)
    desc = builder.finalize(gravity=(G * math.sin(theta), -G * math.cos(theta)))
    inlet = td.Inlet((0.5 * d, 12 * d, y0 + 16 * d, y0 + 26 * d), rate,
                     diameter=(0.8 * d, 1.2 * d), velocity=(0.3, -0.3), seed=args.seed)
    outlet = td.Outlet((x_end + 0.5 * d, box_w, 0.0, box_h))
    win = (0.5 * length, 0.8 * length)                   # the measuring window's x range
    width = win[1] - win[0]
    bins = np.arange(0, 30) * d + y0                     # bin edges [m] above the base's centres
    mom, mass_bins, weight_above = np.zeros(len(bins) - 1), np.zeros(len(bins) - 1), []
    heights, sxy, syy, counts = [], [], [], []
    # room for as many discs as the box could hold at all (the smallest, packed at 0.9)
    room = int(0.9 * box_w * box_h / (math.pi * (0.8 * args.radius) ** 2))
    with td.Simulation(desc, adapt_dt=True, max_radius=0.6 * d, reserve=(room, room)) as sim:
        print("effects:", ", ".join(sim.effects.names_on()))

        def feed(s):
            inlet(s)
            outlet(s)

        sim.run(duration=develop, observe=feed, interval=0.005)
        out_start, in_start, t_start = outlet.removed, inlet.inserted, sim.time
        while sim.time - t_start < measure:
            sim.run(duration=args.sample, observe=feed, interval=0.005)
            free = ~np.asarray(sim.description.body_kinematic, bool)
            b = sim.bodies()
            x, y = b.position[free].T
            m, vx = sim.description.body_mass[free], b.velocity[free, 0]
            sel = (x >= win[0]) & (x < win[1]) & (y > y0)
            k = np.digitize(y[sel], bins) - 1
            ok_bin = (k >= 0) & (k < len(mom))
            np.add.at(mom, k[ok_bin], (m * vx)[sel][ok_bin])
            np.add.at(mass_bins, k[ok_bin], m[sel][ok_bin])
            weight_above.append([float(m[sel][y[sel] > e].sum()) for e in bins[:-1]])
            heights.append(2.0 * float(np.average(y[sel] - y0, weights=m[sel])) if sel.any() else 0.0)
            s = td.stress(sim, region=(win[0], win[1], y0, box_h))
            sxy.append(-float(s[0, 1]))
            syy.append(float(s[1, 1]))
            counts.append(int(free.sum()))
        t_measured = sim.time - t_start
        out_rate = (outlet.removed - out_start) / t_measured
        in_rate = (inlet.inserted - in_start) / t_measured
        free = ~np.asarray(sim.description.body_kinematic, bool)
        in_chute = int(free.sum())
        x, y = sim.bodies().position[free].T
        # a disc below the base's centre line upstream of its end fell through it; one outside
        # the box or not finite left the scene
        fell = int(np.sum(~(np.isfinite(x) & np.isfinite(y)) | ((x < x_end) & (y < y0))
                          | (x < 0) | (x > box_w) | (y < 0) | (y > box_h)))
        steps = sim.step_count
        snapshot = td.snapshot_of(sim, caption=f"{args.angle:g} degrees, t = {sim.time:.2f} s") \
            if args.out else None
    h = float(np.mean(heights))
    u = np.where(mass_bins > 0, mom / np.maximum(mass_bins, 1e-300), np.nan)
    centre = 0.5 * (bins[:-1] + bins[1:]) - y0
    sigma = G * math.cos(theta) * np.mean(weight_above, axis=0) / width     # at the bin edges
    sigma_mid = 0.5 * (sigma[:-1] + sigma[1:]) if len(sigma) > 1 else sigma
    bulk = np.flatnonzero((centre > 3 * d) & (centre < h - 3 * d) & np.isfinite(u))
    print(f"{steps} steps; inflow {in_rate:.4g} discs/s, outflow {out_rate:.4g} discs/s over "
          f"{t_measured:.3g} s; {in_chute} discs in the chute; flow depth h = {h / d:.3g} d")
    print(" y/d     u [m/s]   sigma_yy [Pa]")
    for k in range(len(centre)):
        if mass_bins[k] > 0 and centre[k] < h + d:
            print(f" {centre[k] / d:5.2f} {u[k]:10.4f} {sigma_mid[min(k, len(sigma_mid) - 1)]:13.4g}")
    inertial = float("nan")
    if len(bulk) >= 2:
        shear_rate = np.gradient(u, centre)[bulk]
        local = shear_rate * d / np.sqrt(np.maximum(sigma_mid[np.minimum(bulk, len(sigma_mid) - 1)], 1e-300)
                                         / DENSITY)
        inertial = float(np.mean(local))
        print(f"bulk ({len(bulk)} bins, {centre[bulk[0]] / d:.2g}..{centre[bulk[-1]] / d:.2g} d): "
              f"I = {inertial:.4g} (from {local.min():.3g} to {local.max():.3g})")
    else:
        print("bulk: the flow is too thin for 2 bins 3 d clear of the base and the surface")
    ratio = float(np.mean(sxy) / np.mean(syy))
    # --small measures over 0.3 s of a 40 d chute: its ratio scattered 0.339-0.405 over runs of
    # seeds 1-3 with and without re-sorting the memory order (mean 0.372): 10 % is within that
    # scatter, so the small chute is held to 20 %; the default chute's seeds gave 0.396-0.423
    ok = report_check("window -sigma_xy / sigma_yy = tan(theta)", ratio, math.tan(theta),
                      0.2 if args.small else 0.1)
    ok &= report_check("outflow rate = inflow rate [discs/s]", out_rate, in_rate, 0.1)
    ok &= report_check("discs through the base or out of the box", fell, 0, 0, "at-most")
    ok &= len(bulk) >= 2
    published = (math.tan(theta) - MU_MIN) / B_SLOPE
    difference = report_compare("bulk I with da Cruz et al. 2005 at mu = tan(theta)", inertial,
                                published, "a short chute fed at one end, not their plane shear")
    if snapshot is not None:
        td.write_png(args.out, td.render_frame(snapshot, height=300))
        print(f"wrote {args.out}")
    result = dict(angle=args.angle, depth=h, inflow=in_rate, outflow=out_rate, fell=fell,
                  inserted=inlet.inserted, removed=outlet.removed, in_chute=in_chute,
                  stress_ratio=ratio, inertial_number=inertial, published=published,
                  difference=difference, profile=dict(y=centre.tolist(), u=np.nan_to_num(u).tolist()),
                  ok=bool(ok))
    return finish(args.json, result, ok, started)


if __name__ == "__main__":
    sys.exit(main())
