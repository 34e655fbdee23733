"""The numerical-stability suite: hard cases and the invariants an explicit DEM step must keep.

Owns: the hard cases (``CASES``: name -> ``Case``), each a function building a small scene (a
``Simulation`` and, for servo cases, the biaxial protocol whose servo drives the
walls), the runner ``run_case`` that
steps a case while checking invariants every few steps, and ``unstable_factor`` that finds the
first time-step factor (dt / critical step) at which a case breaks; ``SuiteTask`` and
``run_suite_task``, one case as a task of ``taichidem.studies.ensemble.run_tasks`` (what the app
submits to local worker processes or a Dask cluster).

Over 500 lines because each hard case is a scene built here beside the invariants and the
runner that judge it, so that a case reads with its checks; cases and runner are the two
modules it would split into.

Invariants checked by ``run_case`` at every check (every ``check_every`` steps and at the end):

* ``finite``: every body position, velocity and spin is finite.
* ``energy``: total energy (kinetic + spring energy, ``Simulation.energy``) never exceeds what the
  scene put in, E_in = E_0 + W_walls, by more than the case's relative tolerance. W_walls is the
  work of moving walls on the discs, integrated over every servo interval as
  sum_w F_w * u_w * dt (trapezoid of the wall force over the interval, u_w the inward speed).
  The energy at step n is time-centred: spring energy at x_n plus the mean of the kinetic
  energies at v_(n-1/2) and v_(n+1/2) (leapfrog keeps velocities half a step out of phase; the
  naive sum has an O(omega dt) error, the centred one O((omega dt)^2)).
* ``contained``: no disc leaves the box: no disc centre is beyond a wall by more than the
  largest disc diameter (the escape margin of ``taichidem.record.guard``). A small disc of a clump may
  sink past its own radius into a soft wall while its clump is still held by the others.
* ``overlap_disc`` / ``overlap_wall``: the largest disc-disc overlap stays below a stated fraction
  of the smaller radius of the pair, the largest disc-wall overlap below a fraction of the disc
  radius.
* case-specific ones: ``no_tunnelling`` (no disc centre ever behind a wall), ``servo_overshoot``,
  ``servo_reached``, ``kinetic_small``, ``drift``.

"Unstable" (``run_case(...)["unstable"]``, ``unstable_factor``) means the run blew up: a
non-finite state, an escaped disc, a disc centre behind a wall where ``no_tunnelling`` is checked,
or an energy above the input by more than ``ENERGY_BLOWUP`` (50 %). The case's energy tolerance
(a few %) is an accuracy bound, broken well before the blow-up (``unstable_factor`` reports both);
overlaps, overshoot and drift are accuracy bounds too.

A conservative case (frictionless, undamped) must also not lose more than its energy tolerance:
the leapfrog scheme gains or loses energy at contact onsets, by O((omega dt)^2).

Where the energy tolerances come from (docs/stability.md, "Where the tolerances come from"):

* ``ORDER``: the leapfrog energy error is second order, err(s) ~ (omega dt)^2 ~ s^2, so at the
  default safety 0.5 it is 16 x the error at safety 0.125, where the scheme is in its asymptotic
  regime; times ``ENVELOPE`` = 2, the largest ratio of the worst-phase error constant
  e(h) / h^2 of one linear contact between h and h / 4 for h = omega dt in [0.5, 0.75] (the
  leapfrog over every onset phase, computed; the constant swings with h because a contact's
  duration in steps is not a whole number). The bound of a conservative case at safety 0.5 is
  ORDER x ENVELOPE x |error at safety 0.125 over the same simulated time| = 32 x that error.
* ``BIAS``: where energy is dissipated (friction, damping) the leapfrog's own error is masked
  below zero and no order can be read off; there the bound is the time-centred estimator's
  excess over the step's invariant, 1/4 dt^2 sum F_i^2 / m_i <= s^2 rho^2 E_el (Cauchy-Schwarz
  over a body's contacts with dt <= s sqrt(m_i / K_i); rho the unbalanced-force ratio of a
  body), 0.02 for any packing whose bodies keep rho <= 0.28 at s = 0.5.
* ``fine_clump`` (four clumps, few collisions): the ORDER rule, with the error constant
  |err| / s^2 taken as the largest of five runs at s = 0.10-0.16 rather than from the one run
  at 0.125: with few collisions a run samples few onset phases, and the constant scatters
  between runs (0.045-0.24 over ten safeties 0.1-0.6, with no trend); stated with the case.

Time step: every case runs at dt = safety x the critical step of ``Simulation.critical_dt`` at the
start (min over bodies of sqrt(m/K_t), sqrt(I/K_r)); the servo cases also shrink dt to
safety x critical every ``CONSOLIDATION_CHECK`` steps as ``taichidem.protocol`` does. A safety
factor above 1 sets dt past the critical step (as ``allow_unstable_dt=True`` does).
"""
from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from taichidem import paper
from taichidem.engine import runtime
from taichidem.measure import coordination
from taichidem.sample.builder import WorldBuilder
from taichidem.sample.clumps import clump_from_polygon, make_particle
from taichidem.sample.packing import SampleSpec
from taichidem.scene import INWARD_SIGN
from taichidem.scene.materials import Material
from taichidem.scene.validate import check_range
from taichidem.scene.walls import box_walls

__all__ = [
    "CASES",
    "STABILITY_INVARIANTS",
    "BuiltCase",
    "Case",
    "SuiteTask",
    "Tolerances",
    "build_case",
    "case_names",
    "contact_energy_error",
    "run_case",
    "run_suite_task",
    "settled_sample",
    "sliver_polygon",
    "unstable_factor",
]

STABILITY_INVARIANTS = ("finite", "energy", "contained", "no_tunnelling")
"""The invariants a blow-up breaks (``energy`` counts as unstable only beyond
``ENERGY_BLOWUP``); overlaps, overshoot and drift bound accuracy."""

ENERGY_BLOWUP = 0.5
"""Energy above the input by this fraction (50 %) counts as a blow-up (``unstable``), whatever
the case's (much smaller) energy tolerance: an accuracy tolerance is broken long before the
integration diverges."""

PAPER_KN = 1.0e8          # disc kn = ks of the paper [N/m]
PAPER_PRESSURE = paper.CONFINING_STRESS  # sigma_0 of the paper [Pa]
SERVO_INTERVAL = 10       # steps between servo updates (BiaxialSpec default)
CONSOLIDATION_CHECK = 500  # steps between dt updates in the servo cases (BiaxialSpec default)

SAMPLE_SPEC = dict(edges=6, width=0.06, height=0.08, seed=3)
"""The small settled sample most cases start from: 27 hexagon-ish clumps, about 600 discs."""
PACKING_SPEC = dict(edges=0, width=0.08, height=0.08, seed=3)
"""The settled disc packing of the long run: 30 discs."""


# --------------------------------------------------------------------------------------------
# data

@dataclass(frozen=True)
class Tolerances:
    """Bounds of one case. energy: relative excess (E - E_in) / E_in; overlap_disc: largest
    disc-disc overlap / smaller radius; overlap_wall: largest disc-wall overlap / disc radius.
    conservative: the scene dissipates nothing (frictionless, undamped), so the energy must also
    not fall by more than ``energy``."""
    energy: float = 0.02
    overlap_disc: float = 0.25
    overlap_wall: float = 0.25
    conservative: bool = False


@dataclass
class BuiltCase:
    """A built case: its simulation, plus optional hooks.

    servo: the ``BiaxialRun`` whose wall control drives the walls (its consolidation servo, set
    inside the step), or None for fixed walls; its wall stresses are read every ``control_every``
    steps (its servo interval: the wall velocities are constant in between, which the wall-work
    account needs);
    on_check(scene, probe, step) records case measures at each check; finish(scene, probe) ->
    {invariant: (held, value, bound)}; tunnelling: check that no disc centre is ever behind a
    wall. ``probe`` is the dict of one run's measurements.
    ``reset()`` puts the world back in its built state (no recompilation), so one scene serves
    many runs (``unstable_factor``)."""
    sim: object
    servo: object = None
    control_every: int = 0
    adapt_dt: bool = False
    on_check: Callable | None = None
    finish: Callable | None = None
    tunnelling: bool = False
    data: dict = field(default_factory=dict)
    _initial: dict | None = field(default=None, repr=False)
    dt_critical: float = 0.0

    def __post_init__(self):
        self._initial = self.sim.world.state()
        self.dt_critical = float(self.sim.dt_critical)

    def reset(self, safety: float) -> None:
        """Back to the built state, with dt = safety x the critical step at the start."""
        w, s = self.sim.world, self.sim
        s.reset()  # no contact history: the last run's shear springs must not carry over
        w.set_state({k: self._initial[k] for k in w.STATE_FIELDS})
        s.rebuild()
        s.dt = safety * self.dt_critical

    def destroy(self) -> None:
        self.sim.destroy()


@dataclass(frozen=True)
class Case:
    """One hard case: how to build it, how long to run it, what it must keep and why."""
    name: str
    title: str
    build: Callable[[], BuiltCase]
    steps: int
    quick_steps: int
    check_every: int
    tolerances: Tolerances
    reason: str


# --------------------------------------------------------------------------------------------
# building blocks

@functools.lru_cache(maxsize=4)
def settled_sample(edges=6, width=0.06, height=0.08, seed=3):
    """A small settled sample (``taichidem.protocol.preparation.make_sample``), made once per process."""
    from taichidem.protocol.preparation import make_sample
    return make_sample(SampleSpec(edges=edges, width=width, height=height, seed=seed))


def _world(desc, safety=0.5):
    """The case's simulation; its start is not checked for overlaps (some cases start so)."""
    from taichidem.engine import Simulation
    return Simulation(desc, safety=safety, max_overlap=None)


def _walls_like(desc, *, kn_lateral, kn_platen, ks=0.0, friction=0.0):
    xl, xr, yb, yt = (w.position for w in desc.walls)
    return box_walls(xr - xl, yt - yb, kn_lateral=kn_lateral, kn_platen=kn_platen, ks=ks,
                     friction=friction, x0=xl, y0=yb)


def _shaken(desc, *, speed=0.5, spin=50.0, seed=7):
    """Random body velocities (|v| = speed [m/s], random direction) and spins in [-spin, spin]."""
    rng = np.random.default_rng(seed)
    b = desc.body_count
    ang = rng.uniform(0, 2 * math.pi, b)
    vel = speed * np.column_stack([np.cos(ang), np.sin(ang)])
    return vel, rng.uniform(-spin, spin, b)


def shaken_sample(*, material: Material, kn_lateral=3.0e7, kn_platen=3.0e8, speed=0.5,
                  spin=50.0) -> BuiltCase:
    """The settled sample, undamped, with the given material and walls, every body kicked to
    ``speed`` in a random direction with a random spin: a dense packing that rattles against
    its walls."""
    sample = settled_sample(**SAMPLE_SPEC)
    d = sample.description
    vel, om = _shaken(d, speed=speed, spin=spin)
    desc = d.with_options(materials=(material,), local_damping=0.0,
                          walls=_walls_like(d, kn_lateral=kn_lateral, kn_platen=kn_platen),
                          body_velocity=vel, body_spin=om)
    return BuiltCase(_world(desc))


def sliver_polygon(radius=0.01, b=(0.999, 0.999, 0.03), alpha0=0.0) -> np.ndarray:
    """The paper's Eq. 1-3 triangle with delta = 1 and given b_k, vertices built directly:
    theta_k = 2 pi [1 + (2 b_k - 1)] / 3, normalised to sum 2 pi. With b = (1, 1, ~0) two
    vertices nearly coincide: a needle as long as the circle's diameter with a sharp tip."""
    b = np.asarray(b, float)
    theta = 2 * math.pi * (1 + (2 * b - 1) * 1.0) / 3
    theta *= 2 * math.pi / theta.sum()
    ang = alpha0 + np.cumsum(theta)
    return np.column_stack([radius * np.cos(ang), radius * np.sin(ang)])


def _box_state(world):
    return world.state()["wall_position"]


# --------------------------------------------------------------------------------------------
# the cases

FRICTIONLESS = Material(friction=0.0)


def _walls(factor=None):
    """Shaken frictionless sample; walls ``factor`` x the disc kn, or the paper's (None)."""
    if factor is None:
        return shaken_sample(material=FRICTIONLESS)
    return shaken_sample(material=FRICTIONLESS, kn_lateral=factor * PAPER_KN,
                         kn_platen=factor * PAPER_KN)


def _spinning(material):
    """Shaken sample with the paper's walls where spin dominates: |v| = 0.2 m/s and spins up to
    300 rad/s (rim speed about 2 m/s), so the tangential springs and the rotational critical
    step carry the case."""
    return shaken_sample(material=material, speed=0.2, spin=300.0)


def _fine_clump():
    """Four hexagons (circumscribed diameter 20 mm) meshed at h = 2 mm: discs about 1/10 of the
    particle across (mean radius 0.97 mm), 86 per clump; thrown at each other and at the walls at 1.8 m/s, spinning
    at 200 rad/s, undamped, frictionless: a face contact engages ten or more disc pairs."""
    rng = np.random.default_rng(11)
    b = WorldBuilder(materials=(FRICTIONLESS,), walls=box_walls(0.07, 0.07))
    spots = [(0.018, 0.018), (0.052, 0.018), (0.018, 0.052), (0.052, 0.052)]
    vels = [(1.5, 1.0), (-1.0, 1.5), (1.0, -1.5), (-1.5, -1.0)]
    for k, (p, v) in enumerate(zip(spots, vels)):
        c = make_particle(6, 0.01, rng, h=0.002)
        b.add_clump(c, position=p, angle=0.3 * k, velocity=v, spin=(-1) ** k * 200.0)
    return BuiltCase(_world(b.finalize()))


def _sliver():
    """A delta = 1 triangle with b = (0.999, 0.999, 0.03): a needle 20 mm long, 0.9 mm wide at
    its base, with a 2.7 deg tip, meshed at the paper's h = 3 mm into 7 discs of 0.25-0.9 mm;
    spinning at 400 rad/s (tip speed 4 m/s) 1 mm above the bottom wall and falling onto it at
    1 m/s, in a 40 mm box: it strikes the walls tip first."""
    clump = clump_from_polygon(sliver_polygon(), 0.003)
    b = WorldBuilder(materials=(FRICTIONLESS,), walls=box_walls(0.04, 0.04))
    b.add_clump(clump, position=(0.02, 1e-3 + clump.extent), angle=0.0, velocity=(0.3, -1.0),
                spin=400.0)
    return BuiltCase(_world(b.finalize()))


def _deep_overlap():
    """A hexagonal cluster of 12 discs (r = 5 mm) at spacing 1.7 r, so that every neighbour
    pair overlaps by 30 % of the radius; an unequal pair (6 and 3 mm) overlapping by 30 % of the
    smaller radius; two discs pressed 30 % of their radius into walls 100x the disc stiffness.
    Released at once, undamped, frictionless, in a 100 x 100 mm box: 1.4 kJ/m of spring energy
    turns into discs flying at up to 30 m/s."""
    b = WorldBuilder(materials=(FRICTIONLESS,),
                     walls=box_walls(0.1, 0.1, kn_lateral=100 * PAPER_KN, kn_platen=100 * PAPER_KN))
    r = 0.005
    a = 1.7 * r
    for row in range(3):
        for col in range(4):
            b.add_disc(radius=r, position=(0.03 + col * a + 0.5 * a * (row % 2),
                                           0.05 + row * a * math.sqrt(3) / 2))
    b.add_disc(radius=0.006, position=(0.02, 0.02))
    b.add_disc(radius=0.003, position=(0.02 + 0.006 + 0.003 - 0.3 * 0.003, 0.02))
    b.add_disc(radius=0.005, position=(0.7 * 0.005, 0.09))      # 30 % into the left wall
    b.add_disc(radius=0.004, position=(0.08, 0.7 * 0.004))      # 30 % into the bottom wall
    return BuiltCase(_world(b.finalize()))


def _impact(kn: float, corner: bool):
    """A hexagon clump (circumscribed d = 20 mm, h = 3 mm, disc kn = ks = ``kn``) at 20 m/s (and
    3 m/s sideways) onto a wall 100x stiffer than its discs, face first (its longest edge
    parallel to the wall) or corner first (its farthest disc pointing at the wall), in a 60 mm
    box whose four walls are all that stiff: it bounces between walls about ten times in 1000
    steps. Undamped, frictionless."""
    rng = np.random.default_rng(5)
    c = make_particle(6, 0.01, rng)
    b = WorldBuilder(materials=(Material(kn=kn, ks=kn, friction=0.0),),
                     walls=box_walls(0.06, 0.06, kn_lateral=100 * kn, kn_platen=100 * kn))
    if corner:
        far = np.argmax(np.hypot(c.disc_offset[:, 0], c.disc_offset[:, 1]) + c.disc_radius)
        angle = -math.atan2(c.disc_offset[far, 1], c.disc_offset[far, 0])
    else:
        P = c.polygon
        e = np.roll(P, -1, axis=0) - P
        k = int(np.argmax(np.hypot(e[:, 0], e[:, 1])))
        angle = -math.atan2(-e[k, 0], e[k, 1])   # turn the edge's outward normal to +x
    cth, sth = math.cos(angle), math.sin(angle)
    reach = float(np.max(cth * c.disc_offset[:, 0] - sth * c.disc_offset[:, 1] + c.disc_radius))
    b.add_clump(c, position=(0.06 - reach - 5e-4, 0.03), angle=angle, velocity=(20.0, 3.0))
    scene = BuiltCase(_world(b.finalize()))
    scene.tunnelling = corner
    return scene


def _wall_stresses(world, force):
    xl, xr, yb, yt = _box_state(world)
    width, height = xr - xl, yt - yb
    return np.array([force[0] / height, force[1] / height, force[2] / width, force[3] / width])


def _initial_wall_forces(sim) -> np.ndarray:
    """Normal force on each wall [N] of the state now, from its contacts (before any step has
    summed them)."""
    wc = sim.wall_contacts()
    box = wc.wall < 4
    force = np.zeros(4)
    np.add.at(force, wc.wall[box], wc.normal_force[box])
    return force


def _servo_run(desc, target):
    """The biaxial protocol's consolidation servo (gain 0.5, velocity cap 0.2 m/s, update every
    SERVO_INTERVAL steps, PFC local damping 0.7: BiaxialSpec defaults) asking ``target`` [Pa]
    of every wall of ``desc``."""
    from taichidem.protocol.biaxial import BiaxialRun, BiaxialSpec
    return BiaxialRun(desc, BiaxialSpec(confining_stress=float(target), servo_interval=SERVO_INTERVAL,
                                        check_interval=CONSOLIDATION_CHECK, local_damping=0.7,
                                        # only the stress criterion: equilibrium is not asked
                                        stress_tolerance=0.01, equilibrium_ratio=1e9,
                                        consolidation_steps_max=40000))


def _servo_scene(target, *, prestress=None, overshoot_bound=None, reach_tol=0.01):
    """The settled sample (about 0.75 MPa on its walls after generation) with the paper's
    material and four servo walls asked for ``target`` [Pa] (``_servo_run``). With ``prestress``
    the sample is first consolidated by the same protocol to that stress (every wall within 1 %)
    and the case starts from there, at rest."""
    desc = settled_sample(**SAMPLE_SPEC).description
    if prestress is not None:
        pre = _servo_run(desc, prestress)
        try:
            pre.consolidate()
            state = pre.simulation.world.state()
            walls = tuple(replace(wl, position=float(p))
                          for wl, p in zip(desc.walls, state["wall_position"]))
            desc = desc.with_options(walls=walls, body_position=state["body_position"],
                                     body_angle=state["body_angle"],
                                     body_velocity=np.zeros_like(state["body_velocity"]),
                                     body_spin=np.zeros_like(state["body_spin"]))
        finally:
            pre.destroy()
    run = _servo_run(desc, target)
    sim = run.simulation
    start = _wall_stresses(sim.world, _initial_wall_forces(sim))
    targets = np.full(4, float(target))
    scene = BuiltCase(sim, servo=run, control_every=SERVO_INTERVAL, adapt_dt=True)
    scene.data.update(targets=targets, initial_stress=start)

    def finish(scene, probe):
        out = {}
        final = probe.get("stress_rel_last", np.full(4, math.nan))
        err = float(np.max(np.abs(final)))
        out["servo_reached"] = (bool(err <= reach_tol), err, reach_tol)
        if overshoot_bound is not None:
            over = probe.get("stress_rel_max", math.nan)
            out["servo_overshoot"] = (bool(over <= overshoot_bound), over, overshoot_bound)
        return out

    scene.finish = finish
    return scene


def _servo_8mpa():
    """The settled sample (0.75 MPa) loaded by four servo walls to 8 MPa, 10x the paper's
    0.8 MPa (stiffness number kn / (p 1 m) = 6 instead of 62), and held there."""
    return _servo_scene(10 * PAPER_PRESSURE)


def _servo_100x():
    """The settled sample first relaxed by the servo to 80 kPa, then every wall asked for 100x
    that: 8 MPa."""
    return _servo_scene(10 * PAPER_PRESSURE, prestress=0.1 * PAPER_PRESSURE, overshoot_bound=0.05)


def _settled_long():
    """30 settled discs (``make_sample`` edges=0 in an 80 x 80 mm box, about 0.8 MPa from the
    generation), paper material, PFC local damping 0.7, fixed walls: no body in contact may
    move (rattlers, touching nothing, are left out of the drift)."""
    sample = settled_sample(**PACKING_SPEC)
    desc = sample.description.with_options(local_damping=0.7)
    scene = BuiltCase(_world(desc))
    x0 = desc.body_position.copy()
    d_mean = 0.015
    # a settled packing creeps by much less than its overlaps (~0.1 mm) while the last
    # unbalanced forces relax, then stops: any steady drift or energy injection shows up here
    drift_bound, late_bound, ke_bound = 1e-4 * d_mean, 1e-9, 1e-12

    # A rattler (a body touching nothing) is left out of the drift: PFC local damping scales
    # with the force, so a body without contacts keeps its velocity and flies on (in one sample
    # a disc with no contact moved at 2.7e-5 m/s for 5e5 steps); the energy bounds still
    # hold it, since it can gain nothing
    def on_check(scene, probe, step):
        x = scene.sim.world.state()["body_position"]
        held = np.ones(len(x), bool)
        held[coordination(scene.sim, minimum=1).rattlers] = False   # bodies touching nothing
        probe["drift_max"] = max(probe.get("drift_max", 0.0),
                                 float(np.max(np.linalg.norm(x - x0, axis=1)[held], initial=0.0)))
        probe.setdefault("positions", {})[step] = (x, held)

    def finish(scene, probe):
        pos = probe.get("positions", {})
        steps = sorted(pos)
        late = 0.0
        if len(steps) >= 2:
            half = min(steps, key=lambda s: abs(s - steps[-1] / 2))
            (x1, h1), (xh, hh) = pos[steps[-1]], pos[half]
            late = float(np.max(np.linalg.norm(x1 - xh, axis=1)[h1 & hh], initial=0.0))
        probe["drift_late"] = late
        ke = probe.get("kinetic", [0.0])
        el0 = max(probe.get("elastic0", 0.0), 1e-300)
        ke_rel = float(np.max(ke[len(ke) // 2:])) / el0 if len(ke) else 0.0
        probe["kinetic_late_rel"] = ke_rel
        return {"drift": (probe.get("drift_max", 0.0) <= drift_bound, probe.get("drift_max", 0.0),
                          drift_bound),
                "drift_late": (late <= late_bound, late, late_bound),
                "kinetic_small": (ke_rel <= ke_bound, ke_rel, ke_bound)}

    scene.on_check, scene.finish = on_check, finish
    return scene


CASES: dict[str, Case] = {}


def _add(name, title, build, steps, quick_steps, check_every, tol, reason):
    CASES[name] = Case(name, title, build, steps, quick_steps, check_every, tol, reason)


_add("walls_100x", "walls 100x the disc stiffness (1e10 N/m)", lambda: _walls(100.0),
     # energy: ORDER x ENVELOPE x 3.12e-4 (its error at safety 0.125, 24 000 steps)
     6000, 2000, 20, Tolerances(energy=0.010, overlap_disc=0.9, overlap_wall=0.9, conservative=True),
     "frictionless, undamped: energy conserved to the leapfrog's O((w dt)^2): 32 x its error "
     "at safety 0.125 (3.1e-4); the settled sample starts at 0.49 (disc) / 0.39 (wall) overlap "
     "at 0.75 MPa")
_add("walls_0.01x", "walls 0.01x the disc stiffness (1e6 N/m)", lambda: _walls(0.01),
     # energy: ORDER x ENVELOPE x 3.24e-4 (safety 0.125)
     6000, 2000, 20, Tolerances(energy=0.011, overlap_disc=0.9, overlap_wall=3.0, conservative=True),
     "as walls_100x (32 x 3.2e-4 at safety 0.125); 1e6 N/m walls carry the sample's 0.75 MPa "
     "at about 2 mm per disc: centres do sink behind them (physics), but no disc leaves")
_add("walls_paper", "the paper's walls (3e8 platens, 3e7 lateral)", lambda: _walls(None),
     # energy: ORDER x ENVELOPE x 7.07e-6 (safety 0.125)
     6000, 2000, 20, Tolerances(energy=2.3e-4, overlap_disc=0.9, overlap_wall=0.9, conservative=True),
     "as walls_100x (32 x 7.1e-6 at safety 0.125: the sample is in equilibrium with these "
     "walls, only the kick's 1 % of the energy moves)")
_add("fine_clump", "clumps meshed at h = d/10 (discs 1/10 of the particle)", _fine_clump,
     # energy: ORDER, err(s) = C s^2. Contact count: the stiffest face seen (every step at
     # s = 0.5) is 5 disc pairs; the stiffest normal mode of all contacts then (rotation and
     # coupling included) runs at omega dt = 0.69 (0.22 at s = 0.16): second order. C: the
     # largest |err| / s^2 of the runs at s = 0.10, 0.11, 0.125, 0.14, 0.16 over the case's
     # simulated time, 0.238 (s = 0.11; 0.045 at 0.125). Bound: 0.5^2 x 1.12 x 0.238 = 0.067,
     # 1.12 = the largest worst-phase constant e(h) / h^2 of one linear contact for
     # h <= 0.69 over that for h <= 0.22 (contact_energy_error). Measured at 0.5: -0.052.
     6000, 2000, 20, Tolerances(energy=0.067, overlap_disc=0.5, overlap_wall=0.5, conservative=True),
     "frictionless, undamped: energy conserved to the leapfrog's O((w dt)^2): faces of up to 5 "
     "disc pairs, stiffest mode at w dt = 0.69; 0.5^2 x 1.12 x 0.238, the largest error "
     "constant |err| / s^2 of five runs at safety 0.10-0.16: 6.7 %")
_add("sliver", "sliver needle (n=3, delta=1, b=(1,1,0.03), 2.7 deg tip) spinning into the walls", _sliver,
     # energy: ORDER x ENVELOPE x 2.08e-3 (safety 0.125) = 0.067 allows more; kept at 0.05
     6000, 2000, 5, Tolerances(energy=0.05, overlap_disc=0.5, overlap_wall=0.5, conservative=True),
     "frictionless: energy conserved to O((w dt)^2) (the order bound, 32 x 2.1e-3 at safety "
     "0.125, is 0.067; held at 0.05); tip impacts couple spin and translation")
_add("deep_overlap", "overlaps of 30 % of the radius released at once", _deep_overlap,
     # energy: ORDER x ENVELOPE x 3.28e-3 (safety 0.125) = 0.105 allows more; kept at 0.06
     6000, 2000, 10, Tolerances(energy=0.06, overlap_disc=1.6, overlap_wall=1.0, conservative=True),
     "frictionless, undamped: energy conserved. The released 1.4 kJ/m comes back in collisions "
     "at up to 60 m/s closing speed: overlaps of about one smaller radius at any dt (physics)")
_add("impact_20ms", "20 m/s clump impact, corner first, 1e9 N/m discs on a 1e11 N/m wall",
     lambda: _impact(10 * PAPER_KN, corner=True), 1000, 500, 1,
     # energy: ORDER x ENVELOPE x 2.37e-3 (safety 0.125)
     Tolerances(energy=0.076, overlap_disc=0.25, overlap_wall=0.5, conservative=True),
     "checked every step: no disc centre crosses the wall (the corner disc sinks about "
     "v sqrt(m_eff/k) = 0.3 of its radius); energy within 32 x its error at safety 0.125 "
     "(2.4e-3): 7.6 %")
_add("impact_20ms_paper", "20 m/s clump impact, face first, paper discs (1e8) on a 1e10 wall",
     lambda: _impact(PAPER_KN, corner=False), 1000, 500, 1,
     # energy: ORDER x ENVELOPE x 8.49e-3 (safety 0.125)
     Tolerances(energy=0.28, overlap_disc=0.25, overlap_wall=2.0, conservative=True),
     "checked every step; discs of 1.4 mm sink 1.2 radii at any dt (the paper's stiffness is too "
     "soft for 20 m/s); a face engages 6 discs at once, which the lonely-body critical step "
     "does not foresee: 32 x its error at safety 0.125 (8.5e-3), 28 %")
_add("servo_8MPa", "servo walls load the sample to 8 MPa (10x the paper)", _servo_8mpa,
     # energy: BIAS (damped: the leapfrog's error is masked below zero)
     20000, 8000, 100, Tolerances(energy=0.02, overlap_disc=1.5, overlap_wall=3.0),
     "damped (0.7), frictional: spring + kinetic energy stays below E0 + wall work to the "
     "estimator's bias s^2 rho^2 (0.02 at s = 0.5 for rho <= 0.28); at "
     "kn/(p 1 m) = 6 overlaps reach most of a small disc's radius")
_add("servo_100x", "servo target 100x the current stress (80 kPa -> 8 MPa)", _servo_100x,
     # energy: BIAS, as servo_8MPa
     20000, 8000, 100, Tolerances(energy=0.02, overlap_disc=1.5, overlap_wall=3.0),
     "as servo_8MPa; the approach may overshoot the target by at most 5 %")
_add("friction_0", "friction 0 (ks = kn), spinning sample", lambda: _spinning(Material(friction=0.0)),
     # energy: ORDER x ENVELOPE x 1.68e-5 (safety 0.125)
     6000, 2000, 20, Tolerances(energy=5.4e-4, overlap_disc=0.9, overlap_wall=0.9, conservative=True),
     "frictionless, undamped: energy conserved to the leapfrog's O((w dt)^2): 32 x its error "
     "at safety 0.125 (1.7e-5)")
_add("friction_10", "friction 10 (contacts stick), spinning sample",
     lambda: _spinning(Material(friction=10.0)), 6000, 2000, 20,
     # energy: BIAS (shear springs lose their energy when a contact opens, even at friction 1e9)
     Tolerances(energy=0.02, overlap_disc=0.9, overlap_wall=0.9),
     "sticking shear springs store energy and rarely slide: the sum may not grow beyond the "
     "estimator's bias s^2 rho^2 (0.02 for rho <= 0.28)")
_add("ks_0", "ks = 0 (friction 0.5), spinning sample", lambda: _spinning(Material(ks=0.0)),
     # energy: ORDER x ENVELOPE x 1.68e-5 (safety 0.125; the same run as friction_0)
     6000, 2000, 20, Tolerances(energy=5.4e-4, overlap_disc=0.9, overlap_wall=0.9, conservative=True),
     "ks = 0 switches shear off: frictionless, energy conserved (as friction_0)")
_add("ks_kn", "ks = kn (friction 0.5), spinning sample", lambda: _spinning(Material(ks=PAPER_KN)),
     # energy: BIAS (dissipative)
     6000, 2000, 20, Tolerances(energy=0.02, overlap_disc=0.9, overlap_wall=0.9),
     "Coulomb sliding only dissipates: energy may not grow beyond the estimator's bias "
     "s^2 rho^2 (0.02 for rho <= 0.28)")
_add("settled_1e6", "10^6 steps of a settled packing (30 discs)", _settled_long,
     # energy: BIAS (damped, at rest)
     1_000_000, 100_000, 5000, Tolerances(energy=0.02, overlap_disc=0.5, overlap_wall=0.5),
     "damped: energy only falls (0.02: the estimator's bias s^2 rho^2 for rho <= 0.28); no body moves more than 1e-4 d "
     "(1.5 um), none more than 1e-9 m in the second half; kinetic energy of the second half "
     "below 1e-12 of the spring energy")


def case_names() -> list[str]:
    return list(CASES)


def _case(name) -> Case:
    if name not in CASES:
        raise ValueError(f"case={name!r} is not one of {', '.join(CASES)}")
    return CASES[name]


def build_case(name: str) -> BuiltCase:
    """Build the named case's scene (compiles its kernels: a few seconds)."""
    return _case(name).build()


# --------------------------------------------------------------------------------------------
# the runner

def _energy_parts(sim):
    e = sim.energy()
    return e.elastic, e.kinetic


def _geometry(scene, probe):
    """Finite state, containment and overlaps now; updates the probe."""
    w, s = scene.sim.world, scene.sim
    x = w.state()["body_position"]
    v = w.state()["body_velocity"]
    om = w.state()["body_spin"]
    finite = bool(np.isfinite(x).all() and np.isfinite(v).all() and np.isfinite(om).all())
    if not finite:
        return False
    d = w.state()["disc_position"]
    r = w.desc.disc_radius
    xl, xr, yb, yt = _box_state(w)
    depth = np.max(np.stack([xl - d[:, 0], d[:, 0] - xr, yb - d[:, 1], d[:, 1] - yt], axis=1), axis=1)
    probe["centre_depth_max"] = max(probe.get("centre_depth_max", -math.inf), float(np.max(depth)))
    # escape as the run guard counts it (taichidem.record.guard): a disc centre beyond a wall by more
    # than the largest disc diameter; a clump's small disc may sink past its own radius into a
    # soft wall while the clump is still held
    margin = 2.0 * float(r.max())
    probe["escape_max"] = max(probe.get("escape_max", -math.inf), float(np.max(depth)) / margin)
    c = s.contacts()
    if c.overlap.size:
        frac = c.overlap / np.minimum(r[c.disc_i], r[c.disc_j])
        probe["overlap_disc"] = max(probe.get("overlap_disc", 0.0), float(np.max(frac)))
    wc = s.wall_contacts()
    if wc.overlap.size:
        probe["overlap_wall"] = max(probe.get("overlap_wall", 0.0), float(np.max(wc.overlap / r[wc.disc])))
    return True


def _run_scene(scene: BuiltCase, case: Case, *, safety, steps, check_every, stop_on_failure):
    s = scene.sim
    tol = case.tolerances
    probe: dict = {}
    failures: dict = {}

    def fail(inv, step, msg):
        failures.setdefault(inv, (step, msg))

    moving = scene.servo is not None
    force = _initial_wall_forces(s) if moving else np.zeros(4)
    work = 0.0
    e0 = None
    pending = None          # (step, spring energy at x_n, kinetic energy at v_(n-1/2))
    worst, lowest, last, blowup = -math.inf, math.inf, math.nan, False
    t0 = time.perf_counter()
    n = 0
    while True:
        # 1. finish the energy sample of the previous check (needs v_(n+1/2))
        if pending is not None and n == pending[0] + 1:
            step0, el, ke_a = pending
            pending = None
            _, ke_b = _energy_parts(s)
            e_n = el + 0.5 * (ke_a + ke_b)
            if e0 is None:
                e0 = e_n
            e_in = e0 + work
            err = (e_n - e_in) / e_in if e_in > 0 else (0.0 if e_n == 0 else math.inf)
            if not math.isfinite(err):
                err = math.inf
            worst, last = max(worst, err), err
            lowest = min(lowest, err)
            if tol.conservative and err < -tol.energy:
                fail("energy", step0, f"step {step0}: energy {e_n:.6g} J/m fell below the input "
                                      f"{e_in:.6g} J/m by {-err:.3g} in a conservative scene "
                                      f"(tolerance {tol.energy:g})")
            if err > tol.energy:
                fail("energy", step0, f"step {step0}: energy {e_n:.6g} J/m exceeds the input "
                                      f"{e_in:.6g} J/m by {err:.3g} (tolerance {tol.energy:g})")
            if err > ENERGY_BLOWUP:
                blowup = True
        # 2. check the state at step n
        if (n % check_every == 0 and n < steps) or n == steps:
            if not _geometry(scene, probe):
                fail("finite", n, f"step {n}: a body position, velocity or spin is not finite")
            else:
                if scene.tunnelling and probe.get("centre_depth_max", -1.0) > 0.0:
                    fail("no_tunnelling", n, f"step {n}: a disc centre is "
                                             f"{probe['centre_depth_max']:.3g} m behind a wall")
                if probe.get("escape_max", -1.0) > 1.0:
                    fail("contained", n, f"step {n}: a disc left the box "
                                         f"(a centre {probe['centre_depth_max']:.3g} m beyond a wall)")
                el, ke = _energy_parts(s)
                if not (math.isfinite(el) and math.isfinite(ke)):
                    fail("finite", n, f"step {n}: the energy is not finite")
                else:
                    pending = (n, el, ke)
                    # the step against the critical step of the contacts now (it is fixed at
                    # the start from the contacts then; a lonely body counts one contact)
                    if n % max(check_every, 5) == 0:
                        crit = s.critical_dt()
                        probe["dt_over_critical_max"] = max(
                            probe.get("dt_over_critical_max", 0.0), s.dt / crit if crit > 0 else math.inf)
                    probe.setdefault("kinetic", []).append(ke)
                    probe.setdefault("elastic0", el)
                    if scene.on_check:
                        scene.on_check(scene, probe, n)
        if "finite" in failures or (stop_on_failure and (blowup or "contained" in failures
                                                         or "no_tunnelling" in failures)):
            break
        if n >= steps and pending is None:
            break
        # 3. wall control and time-step update, as the protocol does them
        if moving and n % scene.control_every == 0:
            # the wall stresses the servo acts on now (before the first step: from the contacts)
            wall_force = s.wall_loads().box_force if n > 0 else _initial_wall_forces(s)
            targets = np.full(4, scene.servo.spec.confining_stress)
            rel = (_wall_stresses(scene.sim.world, np.maximum(wall_force, 0.0)) - targets) / targets
            probe["stress_rel_max"] = max(probe.get("stress_rel_max", -math.inf), float(np.max(rel)))
            probe["stress_rel_last"] = rel
        if scene.adapt_dt and n > 0 and n % CONSOLIDATION_CHECK == 0:
            s.dt = min(s.dt, safety * s.critical_dt())
        # 4. advance to the next event
        nxt = [(n // check_every + 1) * check_every]
        if pending is not None:
            nxt.append(pending[0] + 1)
        if moving:
            nxt.append((n // scene.control_every + 1) * scene.control_every)
        if scene.adapt_dt:
            nxt.append((n // CONSOLIDATION_CHECK + 1) * CONSOLIDATION_CHECK)
        if n < steps:
            nxt.append(steps)
        k = min(m for m in nxt if m > n) - n
        s.run(k)
        if moving:
            loads = s.wall_loads()  # the velocities the servo held during these k steps
            f_new = loads.box_force
            inward = np.array(INWARD_SIGN) * loads.box_velocity
            work += float(np.sum(0.5 * (force + f_new) * inward)) * k * s.dt
            force = f_new
        n += k
    wall = time.perf_counter() - t0

    inv = {}
    inv["finite"] = ("finite" not in failures, 0.0 if "finite" in failures else 1.0, 1.0)
    inv["energy"] = ("energy" not in failures,
                     max(worst, -lowest) if tol.conservative else worst, tol.energy)
    esc = probe.get("escape_max", -math.inf)
    inv["contained"] = ("contained" not in failures, esc, 1.0)
    od, ow = probe.get("overlap_disc", 0.0), probe.get("overlap_wall", 0.0)
    inv["overlap_disc"] = (od <= tol.overlap_disc, od, tol.overlap_disc)
    inv["overlap_wall"] = (ow <= tol.overlap_wall, ow, tol.overlap_wall)
    if scene.tunnelling:
        depth = probe.get("centre_depth_max", -math.inf)
        inv["no_tunnelling"] = ("no_tunnelling" not in failures, depth, 0.0)
    if scene.finish:
        for k, v in scene.finish(scene, probe).items():
            inv[k] = v
            if not v[0]:
                fail(k, n, f"{k}: {v[1]:.4g} beyond the bound {v[2]:.4g}")
    unstable = ("finite" in failures or "contained" in failures or "no_tunnelling" in failures
                or blowup)
    return dict(
        case=case.name, title=case.title, conservative=tol.conservative,
        safety=float(safety), dt=float(s.dt),
        dt_critical=scene.dt_critical, steps=int(n), wall_time=wall,
        steps_per_second=n / wall if wall > 0 else math.nan,
        energy_error=worst, energy_min=lowest, energy_final=last, energy_input=(e0 or 0.0) + work, wall_work=work,
        overlap_disc=od, overlap_wall=ow, overlap=max(od, ow),
        invariants={k: bool(v[0]) for k, v in inv.items()},
        values={k: float(v[1]) for k, v in inv.items()},
        bounds={k: float(v[2]) for k, v in inv.items()},
        unstable=bool(unstable), passed=all(bool(v[0]) for v in inv.values()),
        failures={k: msg for k, (step, msg) in failures.items()},
        measures={k: v for k, v in probe.items()
                  if not k.startswith("_") and k not in ("kinetic", "positions", "stress_rel_last")},
    )


def run_case(name: str, *, safety: float = 0.5, steps: int | None = None,
             check_every: int | None = None, quick: bool = False, stop_on_failure: bool = False,
             scene: BuiltCase | None = None) -> dict:
    """Run case ``name`` at dt = safety x critical step, checking the invariants every
    ``check_every`` steps (default: the case's), for ``steps`` steps (default: the case's, or its
    quick count with ``quick``). A ``scene`` from ``build_case`` is reset and reused (no
    recompilation); otherwise one is built and destroyed.

    Returns a dict: case, title, safety, dt, dt_critical, steps (run), wall_time [s],
    steps_per_second, energy_error (largest relative excess over the input energy), overlap_disc,
    overlap_wall, overlap (largest overlap fractions), invariants {name: held}, values and bounds
    per invariant, unstable (a stability invariant broke), passed (all held), failures
    {invariant: message}, measures (case-specific numbers)."""
    case = _case(name)
    check_range("safety", safety, low=0, high=4, low_open=True)
    steps = case.quick_steps if (steps is None and quick) else (case.steps if steps is None else steps)
    check_range("steps", steps, low=1, integer=True)
    check_every = case.check_every if check_every is None else check_every
    check_range("check_every", check_every, low=1, integer=True)
    own = scene is None
    if own:
        scene = case.build()
    try:
        scene.reset(safety)
        return _run_scene(scene, case, safety=safety, steps=steps, check_every=check_every,
                          stop_on_failure=stop_on_failure)
    finally:
        if own:
            scene.destroy()


def unstable_factor(name: str, *, low: float = 0.25, high: float = 4.0, steps: int | None = None,
                    refine: int = 3, scene: BuiltCase | None = None) -> dict:
    """First dt / critical-step factor at which case ``name`` goes unstable: a body state turns
    non-finite, a disc leaves the box (or, where checked, a disc centre crosses a wall), or the
    energy exceeds the input by ``ENERGY_BLOWUP``.

    Sweeps factors low * 2^(k/2) up to ``high``, then bisects ``refine`` times (geometrically)
    between the last stable and the first unstable factor. Each try runs ``steps`` steps
    (default: the case's quick count) and stops at its first blow-up. One scene serves every try.
    Each try sets ``Simulation.dt`` directly to factor x the critical step (past it where the
    factor exceeds 1, which ``allow_unstable_dt=True`` permits at construction).
    Returns dict(case, factor: first unstable factor (inf if none up to ``high``), stable: the
    largest stable factor below it, energy_factor: first factor of the sweep whose energy broke
    the case's (accuracy) tolerance, tries: [(factor, unstable, energy error, failed
    invariants)], wall_time [s])."""
    case = _case(name)
    check_range("low", low, low=0, low_open=True)
    check_range("high", high, low=low)
    check_range("refine", refine, low=0, integer=True)
    steps = case.quick_steps if steps is None else steps
    own = scene is None
    if own:
        scene = case.build()
    t0 = time.perf_counter()
    tries = []
    energy_factor = [math.inf]

    def unstable(f):
        res = run_case(name, safety=f, steps=steps, stop_on_failure=True, scene=scene)
        bad = sorted(k for k in STABILITY_INVARIANTS if k in res["failures"])
        tries.append((float(f), bool(res["unstable"]), float(res["energy_error"]), bad))
        if "energy" in res["failures"]:
            energy_factor[0] = min(energy_factor[0], float(f))
        return res["unstable"]

    try:
        grid = []
        f = low
        while f <= high * (1 + 1e-9):
            grid.append(min(f, high))   # low x 2^(k/2) may round past high: 4.000000000000001
            f *= math.sqrt(2.0)
        stable, first = 0.0, math.inf
        for f in grid:
            if unstable(f):
                first = f
                break
            stable = f
        if math.isfinite(first) and stable > 0:
            lo, hi = stable, first
            for _ in range(refine):
                mid = math.sqrt(lo * hi)
                if unstable(mid):
                    hi = mid
                else:
                    lo = mid
            stable, first = lo, hi
        return dict(case=name, factor=first, stable=stable, energy_factor=energy_factor[0],
                    tries=tries, wall_time=time.perf_counter() - t0)
    finally:
        if own:
            scene.destroy()


def contact_energy_error(h: float, *, phases: int = 400) -> tuple[float, float]:
    """The leapfrog's energy error over one linear contact, worst over ``phases`` onset phases
    (where in a step the contact begins): a unit mass at unit speed onto a unit spring
    (omega = 1, dt = h), stepped as the engine does (v half a step out of phase with x).
    Returns (the largest |E - E0| / E0 during and after the contact, E time-centred as in
    ``run_case``; the net |E - E0| / E0 after it). Both are O(h^2): 0.50 h^2 and up to 0.25 h^2
    for small h. Over h <= 0.69 their worst constants e / h^2 are at most 1.12 x those over
    h <= 0.22 (grids of 400 h values: 0.551 / 0.504 and 0.282 / 0.252): the envelope of the
    fine_clump bound."""
    check_range("h", h, low=0, high=2, low_open=True, high_open=True)
    x = (np.arange(phases) + 0.5) / phases * h        # x_0 in (0, h): contact within step 0
    vm = -np.ones(phases)                              # v_(n-1/2)
    worst = np.zeros(phases)
    for _ in range(int(4.0 / h) + 10):                 # the contact lasts about pi / h steps
        vp = vm - np.minimum(x, 0.0) * h
        energy = 0.5 * np.minimum(x, 0.0) ** 2 + 0.25 * (vm ** 2 + vp ** 2)
        worst = np.maximum(worst, np.abs(2.0 * energy - 1.0))
        x, vm = x + vp * h, vp
    return float(worst.max()), float(np.max(np.abs(vm ** 2 - 1.0)))


# --------------------------------------------------------------------------------------------
# the suite as tasks

@dataclass(frozen=True)
class SuiteTask:
    """One case of the suite as a task (``taichidem.studies.ensemble.run_tasks``): its
    invariant run at ``safety`` (its quick length with ``quick``) and, with ``factor``, the
    search for its first unstable factor. ``steps``: the invariant run's length instead of the
    case's (or its quick one)."""
    name: str
    safety: float = 0.5
    quick: bool = False
    factor: bool = True
    steps: int | None = None

    def cost(self) -> float:
        """Relative cost, for running the longest first: the steps of the invariant run plus
        about ten tries of the quick length for the factor search, each step weighted by
        1 + 20 / check_every (a check reads the contacts into numpy: about 20 steps' time)."""
        case = _case(self.name)
        steps = self.steps or (case.quick_steps if self.quick else case.steps)
        steps += 10 * case.quick_steps if self.factor else 0
        return steps * (1.0 + 20.0 / case.check_every)


def run_suite_task(task: SuiteTask) -> dict:
    """What a worker does with a ``SuiteTask``: Taichi started once per process (one thread,
    unless this process started it already), the case built, run (``run_case``) and searched
    (``unstable_factor``), its scene destroyed. Returns dict(result=``run_case``'s dict,
    factor=``unstable_factor``'s or None, host, pid, worker (``ensemble.where``), wall_time_s).
    The numbers do not depend on the process or its thread count."""
    from taichidem.studies.ensemble import where
    runtime.ensure_init(threads=1)
    t0 = time.perf_counter()
    scene = build_case(task.name)
    try:
        result = run_case(task.name, safety=task.safety, quick=task.quick, steps=task.steps, scene=scene)
        factor = unstable_factor(task.name, scene=scene) if task.factor else None
    finally:
        scene.destroy()
    return dict(result=result, factor=factor, **where(), wall_time_s=time.perf_counter() - t0)
