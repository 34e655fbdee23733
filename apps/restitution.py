"""Two discs collide head on: the linear spring-dashpot gives the restitution it was set for.

The contact law (docs/physics.md "Contacts"): two discs that overlap by delta push each other
apart with Fn = K delta + c d(delta)/dt, where K = k1 k2 / (k1 + k2) is the normal stiffness of
the pair (the two discs' kn in series) and the dashpot is c = 2 zeta sqrt(m_eff K), with zeta the
critical damping ratio ``damping_normal`` and m_eff = m1 m2 / (m1 + m2) the reduced mass of the
two bodies. The dashpot may pull near separation (PFC's full dashpot mode: Fn is not clipped at
zero), so the contact lasts exactly while delta > 0.

Derivation. In contact the overlap obeys m_eff delta'' + c delta' + K delta = 0, with delta(0) = 0
and delta'(0) = v0 (the closing speed). With omega = sqrt(K / m_eff) and zeta < 1 it is
delta(t) = v0 / omega_d exp(-zeta omega t) sin(omega_d t), omega_d = omega sqrt(1 - zeta^2), and
the overlap is back to zero at t = pi / omega_d, where delta' = -v0 exp(-zeta omega pi / omega_d).
The rebound ratio (relative normal speed after / before) is therefore

    e = exp(-pi zeta / sqrt(1 - zeta^2))   <=>   zeta = -ln e / sqrt(pi^2 + ln^2 e),

independent of K, of the masses and of the impact speed, because c is built from the same K and
the same reduced mass as the contact. (Were c built from one disc's mass, or the dashpot not
allowed to pull, e would depend on the mass ratio or come out larger.) The discs here have
different radii (``--radius-ratio``), so the reduced mass matters.

Only viscous damping acts: no friction (mu = 0, so no shear springs and no rotation), no
gravity, no local damping. The check: the measured rebound ratio equals ``--restitution`` within
0.5 %. The time integration (leapfrog, the dashpot sees the velocity half a step old) adds an
error of order dt / (contact duration), so dt is set to the contact duration divided by
``--steps-per-contact``.

    python apps/restitution.py --restitution 0.5 --small
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from _common import check_outputs, positive, report_check

import taichidem as td


def restitution(text: str) -> float:
    value = float(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be in (0, 1) (1 would need no dashpot)")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="restitution.py",
        description="Head-on collision of two discs with a linear spring-dashpot contact; "
                    "checks that the rebound ratio equals the chosen restitution coefficient.")
    p.add_argument("--restitution", type=restitution, default=0.5, metavar="E",
                   help="coefficient of restitution e in (0, 1) (default 0.5); the normal "
                        "damping ratio is zeta = -ln e / sqrt(pi^2 + ln^2 e)")
    p.add_argument("--damping-normal", type=float, default=None, metavar="ZETA",
                   help="use this normal damping ratio in [0, 1) instead of the one derived "
                        "from --restitution (to see what another formula gives: the check "
                        "still compares the rebound ratio with --restitution)")
    p.add_argument("--speed", type=positive, default=1.0,
                   help="closing speed of the two discs before impact [m/s] (default 1)")
    p.add_argument("--radius", type=positive, default=0.005,
                   help="radius of the first disc [m] (default 0.005)")
    p.add_argument("--radius-ratio", type=positive, default=1.5,
                   help="radius of the second disc / radius of the first (default 1.5: "
                        "unequal masses, so the reduced mass matters)")
    p.add_argument("--stiffness", type=positive, default=1.0e8,
                   help="normal stiffness kn of each disc [N/m] (default 1e8; the pair's "
                        "stiffness is the two in series, kn / 2)")
    p.add_argument("--steps-per-contact", type=positive, default=None,
                   help="time steps per contact duration (default 1000, or 400 with --small)")
    p.add_argument("--tolerance", type=positive, default=0.005,
                   help="relative tolerance of the measured rebound ratio (default 0.005)")
    p.add_argument("--small", action="store_true",
                   help="fewer steps per contact (still well inside the tolerance)")
    p.add_argument("--out", default=None,
                   help="optional PNG of the two discs at the deepest overlap (default: none)")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_outputs(parser, out=args.out)
    steps_per_contact = args.steps_per_contact or (400.0 if args.small else 1000.0)
    started = time.perf_counter()
    e = args.restitution
    zeta = -math.log(e) / math.sqrt(math.pi ** 2 + math.log(e) ** 2)
    if args.damping_normal is not None:
        if not 0.0 <= args.damping_normal < 1.0:
            parser.error("--damping-normal must be in [0, 1)")
        zeta = args.damping_normal

    rho = 2650.0
    r1, r2 = args.radius, args.radius * args.radius_ratio
    m1, m2 = rho * math.pi * r1 ** 2, rho * math.pi * r2 ** 2  # [kg per m of thickness]
    m_eff = m1 * m2 / (m1 + m2)
    k_pair = args.stiffness / 2.0                              # kn and kn in series
    contact_time = math.pi / (math.sqrt(k_pair / m_eff) * math.sqrt(1.0 - zeta ** 2))
    dt = contact_time / steps_per_contact

    # discs on the line y = const, a gap of a tenth of the first radius, far from every wall
    gap = 0.1 * r1
    width, height = 6 * (r1 + r2), 3 * (r1 + r2)
    x1 = width / 2 - (r1 + r2 + gap) / 2
    x2 = x1 + r1 + r2 + gap
    u1 = args.speed * m2 / (m1 + m2)   # centre-of-mass frame: zero total momentum
    u2 = -args.speed * m1 / (m1 + m2)
    material = td.Material(density=rho, kn=args.stiffness, ks=args.stiffness, friction=0.0)
    builder = td.WorldBuilder(materials=[material], walls=td.box_walls(width, height))
    builder.add_disc(radius=r1, position=(x1, height / 2), velocity=(u1, 0.0))
    builder.add_disc(radius=r2, position=(x2, height / 2), velocity=(u2, 0.0))
    desc = builder.finalize(damping_normal=zeta)   # no gravity, no local damping, mu = 0

    td.init()
    try:
        sim = td.Simulation(desc, dt=dt)
    except ValueError as exc:   # e.g. a dt above the critical step: too few steps per contact
        parser.error(f"--steps-per-contact {steps_per_contact:g}: {exc}")
    with sim:
        print("effects:", ", ".join(sim.effects.names_on()))
        source = "given" if args.damping_normal is not None else f"from e = {e:g}"
        print(f"zeta_n = {zeta:.6g} ({source}); m1 = {m1:.4g}, m2 = {m2:.4g}, "
              f"m_eff = {m_eff:.4g} kg/m; K = {k_pair:.4g} N/m; contact {contact_time:.4g} s, "
              f"dt = {dt:.4g} s ({steps_per_contact:g} steps per contact)")
        approach = gap / args.speed
        sim.run(duration=0.5 * approach)                     # before impact
        v = sim.bodies().velocity
        before = float(v[0, 0] - v[1, 0])                    # closing speed along +x
        # step through the contact and keep the frame of the deepest overlap
        deepest, deepest_snapshot = 0.0, None
        sim.run(duration=0.5 * approach)
        for _ in range(int(math.ceil(steps_per_contact * 1.5 / 20))):
            sim.run(20)
            c = sim.contacts()
            depth = float(c.overlap.max()) if c.contact_count else 0.0
            if args.out and depth > deepest:
                deepest = depth
                deepest_snapshot = td.snapshot_of(sim, caption=f"e = {e:g}, deepest overlap")
        sim.run(duration=contact_time)                       # well apart again
        if sim.contacts().contact_count:
            print("the discs are still in contact")
            return 1
        v = sim.bodies().velocity
        after = float(v[1, 0] - v[0, 0])                     # separation speed along +x
        print(f"relative normal velocity: before {before:.6g} m/s, after {after:.6g} m/s "
              f"(t = {sim.time:.4g} s, {sim.step_count} steps)")
        momentum = float(m1 * v[0, 0] + m2 * v[1, 0])
        print(f"total momentum after {momentum:.3g} kg m/s per m (was 0)")
        if args.out:
            image = td.render_frame(deepest_snapshot, height=400) if deepest_snapshot else \
                td.render_frame(td.snapshot_of(sim, caption="after"), height=400)
            td.write_png(args.out, image)
            print(f"wrote {args.out}")
    measured = after / before
    ok = report_check("rebound ratio = restitution", measured, e, args.tolerance)
    ok = bool(np.isfinite(measured)) and ok
    print(f"run time {time.perf_counter() - started:.1f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
