"""Feeding and draining a running scene: an inlet that pours bodies in at a rate and waits
for room, an outlet that takes out what reaches it and counts it.

Owns: ``Inlet`` (a region, a rate in bodies per second of simulated time, the sizes and shape
of what it pours, its entry velocity, an optional total), called as an observer of
``Simulation.run``: each call inserts (``Simulation.insert``, no recompiling) the bodies due
since the last, each at a random place in the region (within the box) clear of every disc and
segment wall there (``taichidem.sample.free_positions``); a body that finds no room waits for a later call, as
LAMMPS's ``fix pour`` or PFC's ``ball generate`` would (the feed is then slower than its rate,
and ``waiting`` says by how much). The grid must be made for the largest body the inlet pours
(``Simulation(..., max_radius=inlet.max_radius)``, checked at the first call), and the scene must
hold what it pours (``reserve=``: beyond it ``insert`` refuses, naming it). ``Outlet`` (a
region): each call removes (``Simulation.remove``) the free bodies whose centroid is in it and
adds them to its count, mass and log (time, bodies, mass), for a discharge rate. Both keep
what they have done in ``state_dict()`` (JSON-able, for a checkpoint's meta) and continue from
it with ``load_state_dict``.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from taichidem import paper
from taichidem.sample.builder import WorldBuilder
from taichidem.sample.clumps import DEFAULT_ELEMENT_SIZE, make_particle
from taichidem.sample.packing import free_positions
from taichidem.sample.sizes import SizeDistribution
from taichidem.scene.validate import check_range


def _region(name: str, region) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) [m] (the order of ``Simulation.box`` and ``td.stress``), finite,
    x1 > x0 and y1 > y0; ValueError naming ``name``."""
    try:
        x0, x1, y0, y1 = (float(v) for v in region)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={region!r} must be (x0, x1, y0, y1) [m]") from None
    if not (all(map(math.isfinite, (x0, x1, y0, y1))) and x1 > x0 and y1 > y0):
        raise ValueError(f"{name}={tuple(region)!r} must be finite (x0, x1, y0, y1) with x1 > x0 "
                         "and y1 > y0 [m]")
    return x0, x1, y0, y1


def _occupied(sim, discs, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """What a new body must stay clear of: the discs, and each segment wall as a row of discs
    of radius spacing / 2 every ``spacing`` along it (so that a point clear of them is clear of
    the segment by as much)."""
    xy, r = [discs.position], [discs.radius]
    if sim.world.desc.segment_walls:
        for a, b in sim.wall_loads().segment_walls.segments:
            k = int(np.ceil(float(np.hypot(*(b - a))) / spacing)) + 1
            t = np.linspace(0.0, 1.0, k)[:, None]
            xy.append(a + t * (b - a))
            r.append(np.full(k, 0.5 * spacing * 1.0001))
    return np.concatenate(xy), np.concatenate(r)


class Inlet:
    """Pour bodies into ``region`` (x0, x1, y0, y1) [m] at ``rate`` [bodies/s] from
    ``start`` [s] of simulated time: discs (``edges=0``) or the paper's random ``edges``-gon
    clumps (element size ``element_size`` [m]), circumscribed diameters in ``diameter`` (d_min,
    d_max) [m] drawn by ``sizes`` (a ``td.SizeDistribution``, default uniform by number), of
    material ``material``, entering at ``velocity`` (vx, vy) [m/s]; at most ``total`` bodies
    (None: no limit). ``seed`` fixes the sizes, shapes and places.

    Use it as an observer: ``sim.run(duration=1.0, observe=inlet, interval=0.01)``. Each call
    inserts the bodies due by then (rate x elapsed time, less what it inserted) where they fit;
    the others wait. ``inserted`` (bodies so far), ``waiting`` (due but not placed at the last
    call) and ``indices`` (their body indices, as they were given: a later ``Simulation.remove``
shifts those past a removed body down) report it."""

    def __init__(self, region, rate: float, *, diameter=(paper.DIAMETER_MIN, paper.DIAMETER_MAX), edges: int = 0,
                 sizes: SizeDistribution | None = None, velocity=(0.0, 0.0), material: int = 0,
                 start: float = 0.0, total: int | None = None, element_size: float = DEFAULT_ELEMENT_SIZE,
                 seed: int = 0):
        self.region = _region("Inlet.region", region)
        x0, x1, y0, y1 = self.region
        self.rate = check_range("Inlet.rate", rate, low=0, low_open=True)
        try:
            d_min, d_max = (float(v) for v in diameter)
        except (TypeError, ValueError):
            raise ValueError(f"Inlet.diameter={diameter!r} must be (d_min, d_max) [m]") from None
        check_range("Inlet.diameter min", d_min, low=0, low_open=True)
        check_range("Inlet.diameter max", d_max, low=d_min)
        if d_max > min(x1 - x0, y1 - y0):
            raise ValueError(f"Inlet.diameter max {d_max:g} m does not fit in the region "
                             f"({x1 - x0:g} x {y1 - y0:g} m)")
        self.diameter = (d_min, d_max)
        self.element_size = check_range("Inlet.element_size", element_size, low=0, low_open=True)
        make_particle(edges, 0.5 * d_max, np.random.default_rng(0), element_size)   # edges valid
        self.edges = int(edges)
        self.sizes = sizes if sizes is not None else SizeDistribution()
        if not isinstance(self.sizes, SizeDistribution):
            raise ValueError(f"Inlet.sizes={sizes!r} must be a td.SizeDistribution")
        try:
            vx, vy = (float(v) for v in velocity)
        except (TypeError, ValueError):
            raise ValueError(f"Inlet.velocity={velocity!r} must be (vx, vy) [m/s]") from None
        self.velocity = (check_range("Inlet.velocity x", vx), check_range("Inlet.velocity y", vy))
        self.material = check_range("Inlet.material", material, low=0, integer=True)
        self.start = check_range("Inlet.start", start, low=0)
        self.total = None if total is None else check_range("Inlet.total", total, low=0, integer=True)

        self.rng = np.random.default_rng(check_range("Inlet.seed", seed, low=0, integer=True))
        self.inserted = 0
        self.waiting = 0
        self.indices: list[int] = []
        self._next = None   # the particle drawn for the next place (kept while it waits)
        self._drawn_from: Mapping[str, Any] | None = None   # the generator's state before that particle was drawn
        self._checked = False

    @property
    def max_radius(self) -> float:
        """The largest radius [m] the inlet pours: the Simulation's ``max_radius`` at least."""
        return 0.5 * self.diameter[1]

    def state_dict(self) -> dict:
        """What the inlet has done, as JSON-able values: bodies inserted, waiting, their
        indices, its random generator (and, for a particle drawn that still waits for room, the
        generator before it was drawn). A checkpoint carries it in its meta
        (``sim.save(path, meta={"inlet": inlet.state_dict()})``); an inlet made with the same
        settings then continues from it (``load_state_dict``) as this one would, bit for bit."""
        return dict(inserted=self.inserted, waiting=self.waiting, indices=list(self.indices),
                    rng=self.rng.bit_generator.state,
                    drawn_from=self._drawn_from if self._next is not None else None)

    def load_state_dict(self, d: dict) -> None:
        """Continue from ``state_dict()`` output (the inlet's settings are its own: make it
        with the settings of the inlet that wrote ``d``). ValueError naming a missing or wrong
        entry, and the inlet is left as it was."""
        if not isinstance(d, dict):
            raise ValueError(f"Inlet.load_state_dict: {type(d).__name__} is not an Inlet.state_dict()")
        for key in ("inserted", "waiting", "indices", "rng", "drawn_from"):
            if key not in d:
                raise ValueError(f"Inlet.load_state_dict: entry {key!r} is missing (not an Inlet.state_dict())")
        try:
            inserted = check_range("Inlet state inserted", d["inserted"], low=0, integer=True)
            waiting = check_range("Inlet state waiting", d["waiting"], low=0, integer=True)
            indices = [check_range("Inlet state indices", k, low=0, integer=True) for k in d["indices"]]
        except (TypeError, ValueError) as exc:
            raise ValueError(f"Inlet.load_state_dict: {exc}") from None
        rng = np.random.default_rng(0)
        try:
            drawn = None
            if d["drawn_from"] is not None:   # draw the waiting particle again, from where it was drawn
                rng.bit_generator.state = d["drawn_from"]
                drawn = self._particle(rng)
            rng.bit_generator.state = d["rng"]
        except (TypeError, ValueError, KeyError) as exc:
            raise ValueError(f"Inlet.load_state_dict: its random generator state is damaged ({exc})") from None
        self.rng, self._next, self._drawn_from = rng, drawn, d["drawn_from"]
        self.inserted, self.waiting, self.indices = inserted, waiting, indices

    def due(self, time: float) -> int:
        """Bodies due by ``time`` [s]: rate x (time - start), at most ``total``, less those inserted."""
        n = math.floor(self.rate * max(0.0, time - self.start) + 1e-9)
        if self.total is not None:
            n = min(n, self.total)
        return max(0, n - self.inserted)

    def _check(self, sim) -> None:
        r_max = sim.max_radius
        if self.max_radius > r_max * (1 + 1e-12):
            raise ValueError(f"Inlet: it pours radii up to {self.max_radius:.4g} m, larger than the largest "
                             f"{r_max:.4g} m this simulation's grid was made for: build it with "
                             f"max_radius=inlet.max_radius")
        xl, xr, yb, yt = sim.box()
        x0, x1, y0, y1 = self.region
        if min(x1, xr) <= max(x0, xl) or min(y1, yt) <= max(y0, yb):
            raise ValueError(f"Inlet.region={self.region!r} lies outside the box "
                             f"({xl:g}..{xr:g} x {yb:g}..{yt:g} m)")
        if self.edges and not sim.effects.clumps:
            raise ValueError(f"Inlet: it pours {self.edges}-gon clumps into a scene compiled without "
                             "clumps: build the scene with finalize(effects={'clumps': True})")
        if self.material >= len(sim.description.materials):
            raise ValueError(f"Inlet.material={self.material} out of range [0, "
                             f"{len(sim.description.materials) - 1}] (the scene's materials)")
        self._checked = True

    def _particle(self, rng: np.random.Generator):
        d = self.sizes.draw(rng, *self.diameter)
        return make_particle(self.edges, 0.5 * d, rng, self.element_size)

    def __call__(self, sim) -> int:
        """Insert the bodies due by ``sim.time`` where they find room; returns how many."""
        if not self._checked:
            self._check(sim)
        due = self.due(sim.time)
        if due == 0:
            self.waiting = 0
            return 0
        discs = sim.discs()
        builder = WorldBuilder(materials=sim.description.materials)
        xy, r = _occupied(sim, discs, 0.25 * self.diameter[0])
        xl, xr, yb, yt = sim.box()
        x0, x1, y0, y1 = self.region
        inside = (max(x0, xl), min(x1, xr), max(y0, yb), min(y1, yt))   # the region within the box
        placed = 0
        for _ in range(due):
            if self._next is None:
                self._drawn_from = self.rng.bit_generator.state
                clump = self._particle(self.rng)
            else:
                clump = self._next
            reach = float(np.max(np.hypot(*clump.disc_offset.T) + clump.disc_radius))
            at = free_positions([reach], inside, xy, r, self.rng, attempts=50)[0]
            if not np.all(np.isfinite(at)):
                self._next = clump   # no room: it waits, and so do the ones behind it
                break
            self._next = None
            builder.add_clump(clump, position=tuple(at), velocity=self.velocity, material=self.material)
            xy = np.concatenate([xy, at[None, :]])   # its bounding circle keeps the next ones clear
            r = np.concatenate([r, [reach]])
            placed += 1
        if placed:
            new = sim.insert(builder)
            self.indices.extend(int(b) for b in new)
            self.inserted += placed
        self.waiting = due - placed
        return placed


class Outlet:
    """Take out the free bodies whose centroid lies in ``region`` (x0, x1, y0, y1) [m] (held
    bodies stay). Use it as an observer (``observe=outlet, interval=...``, or both with an
    inlet: ``observe=lambda sim: (inlet(sim), outlet(sim))``). ``removed`` (bodies so far),
    ``mass`` [kg per m] and ``log`` (one (time [s], bodies, mass) row per call that removed
    any) report it. Body indices of the scene shift down past each removed one."""

    def __init__(self, region):
        self.region = _region("Outlet.region", region)
        self.removed = 0
        self.mass = 0.0
        self.log: list[tuple[float, int, float]] = []

    def state_dict(self) -> dict:
        """What the outlet has counted, as JSON-able values (``Inlet.state_dict``)."""
        return dict(removed=self.removed, mass=self.mass, log=[list(row) for row in self.log])

    def load_state_dict(self, d: dict) -> None:
        """Continue counting from ``state_dict()`` output; ValueError naming a wrong entry."""
        try:
            removed = check_range("Outlet state removed", d["removed"], low=0, integer=True)
            mass = check_range("Outlet state mass", d["mass"], low=0)
            log = [(float(t), int(n), float(m)) for t, n, m in d["log"]]
        except (TypeError, KeyError, ValueError) as exc:
            raise ValueError(f"Outlet.load_state_dict: not an Outlet.state_dict() ({exc!r})") from None
        self.removed, self.mass, self.log = removed, mass, log

    def __call__(self, sim) -> int:
        """Remove the free bodies now in the region; returns how many."""
        x0, x1, y0, y1 = self.region
        p = sim.bodies().position
        inside = (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
        held = sim.description.body_kinematic
        if held is not None:
            inside &= ~np.asarray(held, bool)
        gone = np.flatnonzero(inside)
        if gone.size == 0 or gone.size == p.shape[0]:
            return 0
        mass = float(np.sum(sim.description.body_mass[gone]))
        sim.remove(gone)
        self.removed += int(gone.size)
        self.mass += mass
        self.log.append((float(sim.time), int(gone.size), mass))
        return int(gone.size)
