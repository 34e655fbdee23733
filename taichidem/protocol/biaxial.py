"""The biaxial test as a resumable state machine: isotropic servo consolidation, then
strain-controlled shearing.

Owns: ``BiaxialSpec`` (confining stress, strain rate, final strain, servo settings, stop rules,
recording interval), ``BiaxialRun`` (phases "consolidate" -> "shear" -> "done", advanced one
chunk at a time by ``advance()``, each chunk returning its ``Event``s), ``Consolidation`` (how
consolidation ended) and ``coordination_number``. The batch CLI, the live window, GIF capture
and the stability suite all drive this one machine; what they do with the events (write a CSV
row, draw a frame, check an overshoot) is theirs.

Over 500 lines because the two phases, their events, the sanity checks and the checkpoint share
the one run object; the measurement (``measure``), the servo law (``servo``) and the sample
(``preparation``) are modules of their own.

Consolidation: all four walls servo to sigma_0; a check every ``check_interval`` steps, until
every wall is within ``stress_tolerance`` of its target and the assembly is in equilibrium
(PFC's mean unbalanced-force ratio below ``equilibrium_ratio``) or ``consolidation_steps_max``.
Shearing: the platens approach at the axial strain rate with a short start-up ramp, the lateral
walls servo at sigma_0; a history row every ``record_strain`` of axial strain (first row at
eps_a = 0, the consolidated state). The servo runs inside the step (``taichidem.engine.
WallControl``) every ``servo_interval`` steps: wall speed G (F_target - F) with G = alpha_s /
(K_c * servo_interval * dt), capped at ``velocity_max`` - the law of
``taichidem.protocol.servo.WallServo``, which a test holds equal to it.

Physical sanity (docs/physics.md, "Sanity of the biaxial test"): after every chunk the box is
checked - walls not crossed and porosity in (0, 1) - and a run that fails stops with
``SimulationError`` (``taichidem.engine.errors``) naming the step, the strain and what went
wrong; an inertial number above ``QUASI_STATIC_I`` (1e-3) in a history row is warned about once
per run (an ``InertialNumberWarning`` and an Event of kind "warning") with the strain rate that
would keep it below. The last history row lies at ``max_strain`` (at most one step's strain
eps_dot dt beyond it) whatever the servo interval: the last chunk is cut to the steps the
platens need to reach it.

A run saved between two chunks (``save_checkpoint``) and resumed (``BiaxialRun.resume``)
continues bit for bit, its history rows included.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from taichidem import paper
from taichidem.engine import checkpoint
from taichidem.engine.control import WallControl
from taichidem.engine.diagnostics import unbalanced_ratio
from taichidem.engine.errors import SimulationError
from taichidem.engine.simulation import Simulation
from taichidem.protocol import measure
from taichidem.protocol.measure import History
from taichidem.protocol.preparation import Sample
from taichidem.protocol.servo import StrainControl, WallServo
from taichidem.sample.packing import SampleSpec
from taichidem.sample.sizes import SizeDistribution
from taichidem.scene import Material, WorldDescription, check_range

PHASES = ("consolidate", "shear", "done")

QUASI_STATIC_I = 1e-3
"""Inertial number I = eps_dot d sqrt(rho / p) below which a test counts as quasi-static
(docs/physics.md); a history row above it is warned about once per run."""


def record_strain_for(max_strain: float) -> float:
    """The axial strain between history rows of a test to ``max_strain``: 0.1 %, or a fifth of a
    shorter test (so that it still has five rows)."""
    return min(0.001, max_strain / 5)


class InertialNumberWarning(RuntimeWarning):
    """A history row's inertial number is above ``QUASI_STATIC_I``: the test is not quasi-static
    (the stresses carry inertia); the message names the strain rate that keeps I below."""


@dataclass(frozen=True)
class BiaxialSpec:
    """Protocol settings (SI). Defaults: docs/physics.md and the paper (sigma_0 = 0.8 MPa, 15 %)."""
    confining_stress: float = paper.CONFINING_STRESS
    strain_rate: float = 0.5           # axial eps_dot [1/s]; I < 1e-3 needs < 1.16 /s here
    max_strain: float = 0.15
    record_strain: float = 0.001       # history row every 0.1 % of axial strain
    gain_factor: float = 0.5
    velocity_max: float = 0.2          # servo wall speed cap [m/s]
    servo_interval: int = 10           # steps between servo updates
    stress_tolerance: float = 0.005    # every wall within 0.5 % of target
    equilibrium_ratio: float = 0.01    # mean unbalanced force / mean contact force
    consolidation_steps_max: int = 200000
    check_interval: int = 500          # steps between consolidation checks
    ramp_strain: float = 1e-3          # platen speed ramp at the start of shearing
    safety: float = 0.5                # dt = safety x critical step
    local_damping: float = 0.7

    def __post_init__(self):
        check_range("confining_stress", self.confining_stress, low=0, low_open=True)
        check_range("strain_rate", self.strain_rate, low=0, high=100, low_open=True)
        check_range("max_strain", self.max_strain, low=0, high=0.5, low_open=True)
        check_range("record_strain", self.record_strain, low=0, high=self.max_strain, low_open=True)
        check_range("gain_factor", self.gain_factor, low=0, high=1, low_open=True, high_open=True)
        check_range("velocity_max", self.velocity_max, low=0, low_open=True)
        check_range("servo_interval", self.servo_interval, low=1, integer=True)
        check_range("stress_tolerance", self.stress_tolerance, low=0, high=1, low_open=True)
        check_range("equilibrium_ratio", self.equilibrium_ratio, low=0, low_open=True)
        check_range("consolidation_steps_max", self.consolidation_steps_max, low=1, integer=True)
        check_range("check_interval", self.check_interval, low=1, integer=True)
        check_range("ramp_strain", self.ramp_strain, low=0, high=self.max_strain)
        check_range("safety", self.safety, low=0, high=1, low_open=True)
        check_range("local_damping", self.local_damping, low=0, high=1, high_open=True)


@dataclass(frozen=True)
class Event:
    """What a chunk of the test produced.

    kind: "check" (a consolidation check: ``stress_error``, ``ratio``), "consolidated" (the
    consolidation ended, converged or not; the eps_a = 0 "row" follows), "row" (a history row
    recorded: ``row``, a dict keyed by ``measure.HISTORY_COLUMNS``), "warning" (``message``: the
    inertial number of the row before it is above ``QUASI_STATIC_I``, once per run), "done" (max
    strain reached).
    step: the step count after the chunk. stress_error: signed relative error (sigma - sigma_0)
    / sigma_0 of each wall (left, right, bottom, top), shape (4,). ratio: the unbalanced-force
    ratio [-].
    """
    kind: str
    step: int
    row: dict | None = None
    stress_error: np.ndarray | None = None
    ratio: float = math.nan
    message: str = ""


@dataclass(frozen=True)
class Consolidation:
    """How consolidation ended: converged (both criteria met), steps, stress_error (4,) signed
    relative, ratio (unbalanced force ratio), porosity [-] of the consolidated sample."""
    converged: bool
    steps: int
    stress_error: np.ndarray
    ratio: float
    porosity: float


def coordination_number(sim) -> float:
    """Mean particle-particle contacts per particle (a clump pair touching at several disc pairs
    counts once)."""
    c = sim.contacts()
    if c.contact_count == 0:
        return 0.0
    pairs = np.unique(np.stack([np.minimum(c.body_i, c.body_j),
                                np.maximum(c.body_i, c.body_j)], axis=1), axis=0)
    return 2.0 * pairs.shape[0] / sim.world.body_count


class BiaxialRun:
    """One assembly through consolidation and shearing.

    assembly: a ``Sample`` (``taichidem.make_sample``) or any ``WorldDescription`` whose four walls
    enclose the particles. spec: the protocol (default ``BiaxialSpec()``; its ``local_damping``
    replaces the description's). mean_diameter [m] and density [kg/m^3] enter only the inertial
    number: by default the sample's (the mean diameter of its size distribution; its material), or, for a
    description, the mean area-equivalent body diameter and the mass-weighted density.
    simulation_options: further ``Simulation`` options (``skin``, ``mode``, ``parts``). The run's
    ``simulation`` is the engine handle (its reports, ``save_vtk``, ``snapshot_of``).

    Drive it with ``advance()`` (one consolidation check or one history row interval; returns the
    chunk's events) until ``phase == "done"``, or with ``consolidate()`` / ``shear()`` /
    ``run()``. ``rows`` holds the history rows so far, ``history()`` them as a ``History``.
    """

    def __init__(self, assembly, spec: BiaxialSpec | None = None, *, mean_diameter=None,
                 density=None, simulation_options: dict | None = None):
        spec = spec or BiaxialSpec()
        if isinstance(assembly, Sample):
            sample, desc = assembly, assembly.description
            mean_diameter = mean_diameter or sample.spec.sizes.mean(sample.spec.diameter_min,
                                                                    sample.spec.diameter_max)
            density = density or sample.spec.material.density
        elif isinstance(assembly, WorldDescription):
            sample, desc = None, assembly
            mean_diameter = mean_diameter or float(np.mean(2.0 * np.sqrt(desc.body_area / math.pi)))
            density = density or float(np.sum(desc.body_mass) / np.sum(desc.body_area))
        else:
            raise ValueError(f"assembly={type(assembly).__name__}: BiaxialRun takes a Sample or a "
                             "WorldDescription")
        check_range("mean_diameter", mean_diameter, low=0, low_open=True)
        check_range("density", density, low=0, low_open=True)
        simulation = Simulation(desc.with_options(local_damping=spec.local_damping), safety=spec.safety,
                                max_overlap=None, **(simulation_options or {}))
        self._setup(sample, spec, simulation, float(mean_diameter), float(density))
        self._enter("consolidate")

    def _setup(self, sample, spec, simulation, mean_diameter, density):
        self.sample = sample
        self.spec = spec
        self.simulation = simulation
        self.mean_diameter = mean_diameter
        self.density = density
        self.phase = "consolidate"
        self.rows: list[dict] = []
        self.solid_area = float(np.sum(simulation.description.body_area))
        self.height_ref = self.width_ref = None
        self.porosity_consolidated = math.nan
        self.consolidation_steps = 0
        self.consolidation_converged = False
        self.shear_steps = 0
        self.wall_time = 0.0
        self._shear = None  # t_start, next_record, eps while shearing
        self.inertial_warned = False  # the inertial-number warning was given (once per run)
        self._destroyed = False
        self.servo = WallServo(target_stress=spec.confining_stress, gain_factor=spec.gain_factor,
                               velocity_max=spec.velocity_max)

    # -- measures ------------------------------------------------------------------------
    def _lengths(self):
        xl, xr, yb, yt = self.simulation.wall_loads().box_position
        return xr - xl, yt - yb

    def stress_errors(self) -> np.ndarray:
        """Signed relative error (sigma - sigma_0) / sigma_0 of each wall now, shape (4,)."""
        self._live()
        force = self.simulation.wall_loads().box_force
        width, height = self._lengths()
        return np.array([self.servo.stress_error(float(force[wi]), height if wi < 2 else width)
                         for wi in range(4)])

    def _row(self) -> dict:
        e = self.simulation.energy()
        return measure.history_row(
            step=int(self.simulation.step_count), time=float(self.simulation.time),
            wall_position=self.simulation.box(), wall_force=np.maximum(self.simulation.wall_loads().box_force, 0.0),
            height_ref=self.height_ref, width_ref=self.width_ref, solid_area=self.solid_area,
            coordination=coordination_number(self.simulation), kinetic_energy=e.kinetic,
            strain_rate=self.spec.strain_rate, mean_diameter=self.mean_diameter, density=self.density,
            target_lateral_stress=self.spec.confining_stress)

    def history(self) -> History:
        """The history rows so far as typed numpy columns (readable after ``destroy()``)."""
        return History.from_rows(self.rows)

    def _check_box(self) -> None:
        """SimulationError unless the walls enclose a box (left < right, bottom < top) whose
        porosity 1 - A_solid / (W H) lies in (0, 1): crossed platens or a box smaller than the
        particles' own area are not a packing any more (docs/physics.md)."""
        sim = self.simulation
        xl, xr, yb, yt = (float(v) for v in sim.wall_loads().box_position)
        step = int(sim.step_count)
        where = f"step {step}" + (f" (eps_a = {100 * self._shear['eps']:.3g} %)"
                                  if self._shear is not None else " (consolidation)")
        if not (yt > yb and xr > xl):
            which = "platens (bottom and top walls)" if not yt > yb else "lateral walls"
            raise SimulationError(
                f"{where}: the {which} crossed: bottom y = {yb:.6g} m, top y = {yt:.6g} m, "
                f"left x = {xl:.6g} m, right x = {xr:.6g} m; the walls moved through the "
                f"sample (lower strain_rate = {self.spec.strain_rate:g} /s or velocity_max = "
                f"{self.spec.velocity_max:g} m/s)", step=step, quantity="walls crossed")
        n = 1.0 - self.solid_area / ((xr - xl) * (yt - yb))
        if not 0.0 < n < 1.0 or not math.isfinite(n):
            raise SimulationError(
                f"{where}: porosity {n:.4g} is outside (0, 1): the box ({xr - xl:.6g} x "
                f"{yt - yb:.6g} m) is smaller than the particles' own area "
                f"({self.solid_area:.6g} m^2), so they are pressed into each other, not packed "
                f"(lower strain_rate = {self.spec.strain_rate:g} /s; I scales with it)",
                step=step, quantity="porosity")

    def _inertial_warning(self, row: dict) -> list:
        """The once-per-run warning of a row whose inertial number is above QUASI_STATIC_I."""
        value = float(row["inertial_number"])
        if self.inertial_warned or not value > QUASI_STATIC_I:
            return []
        self.inertial_warned = True
        rate = self.spec.strain_rate
        where = (f"inertial number I = {value:.3g} at eps_a = {100 * float(row['eps_a']):.3g} % "
                 f"(step {int(row['step'])}) is above {QUASI_STATIC_I:g}: the test is not "
                 f"quasi-static at strain_rate = {rate:g} /s")
        if math.isfinite(value):
            keep = rate * QUASI_STATIC_I / value
            message = (f"{where}; I scales linearly with the rate, so strain_rate <= {keep:.3g} /s "
                       f"keeps it below {QUASI_STATIC_I:g}")
        else:
            message = (f"{where}: the sample carries no stress (mean stress <= 0), so no strain "
                       "rate keeps I finite; consolidate it first (confining_stress)")
        # one line, no source line under it: where the run was driven from says nothing here
        warnings.warn_explicit(message, InertialNumberWarning, "taichidem.protocol.biaxial", 0,
                               module="taichidem.protocol.biaxial")
        return [Event("warning", int(row["step"]), message=message)]

    def _record(self) -> list:
        """Append a history row of the state now; its events ("row", maybe "warning")."""
        self.rows.append(self._row())
        events = [Event("row", self.simulation.step_count, row=self.rows[-1])]
        return events + self._inertial_warning(self.rows[-1])

    def _live(self) -> None:
        """RuntimeError if this run was destroyed (or its world cannot be used any more)."""
        if self._destroyed:
            raise RuntimeError("this BiaxialRun was destroyed (BiaxialRun.destroy()); its rows "
                               "stay readable (rows, history(), summary()); start a new run or "
                               "BiaxialRun.resume a checkpoint")
        try:
            self.simulation._live()
        except RuntimeError as exc:
            raise RuntimeError(f"this BiaxialRun can no longer be used ({exc}); start a new run "
                               "or BiaxialRun.resume a checkpoint") from None

    # -- the state machine -----------------------------------------------------------------
    def _enter(self, phase: str) -> None:
        """Set the walls for ``phase``: all four servoed (consolidate), lateral servo + platens
        at the strain rate (shear), all at rest (done)."""
        spec, sim = self.spec, self.simulation
        self.phase = phase
        sim.set_wall_velocity(np.zeros(4))
        if phase == "done":
            sim.set_wall_control(None)
            return
        servo = self.servo
        common = dict(target_stress=servo.target_stress, gain_factor=servo.gain_factor,
                      velocity_max=servo.velocity_max, approach_speed=servo.approach_speed,
                      interval=spec.servo_interval)
        if phase == "consolidate":
            sim.set_wall_control(WallControl(servo=(0, 1, 2, 3), **common))
        else:
            control = StrainControl(ramp_strain=spec.ramp_strain)
            sim.set_wall_control(WallControl(
                servo=(0, 1), platen_speed=control.platen_speed(spec.strain_rate, self.height_ref),
                start_time=self._shear["t_start"], ramp_time=control.ramp_time(spec.strain_rate),
                **common))

    def advance(self) -> list[Event]:
        """Run one chunk: a consolidation check of ``check_interval`` steps, or the steps to the
        next history row. Returns what it produced (nothing once done)."""
        self._live()
        t0 = time.perf_counter()
        try:
            if self.phase == "consolidate":
                return self._consolidation_check()
            if self.phase == "shear":
                return self._shear_interval()
            return []
        finally:
            self.wall_time += time.perf_counter() - t0

    def _consolidation_check(self) -> list[Event]:
        spec, sim = self.spec, self.simulation
        sim.run(spec.check_interval)
        self.consolidation_steps += spec.check_interval
        self._check_box()
        sim.dt = min(sim.dt, spec.safety * sim.critical_dt())
        err = self.stress_errors()
        ratio = unbalanced_ratio(sim)
        events = [Event("check", sim.step_count, stress_error=err, ratio=ratio)]
        converged = bool(np.all(np.abs(err) <= spec.stress_tolerance) and ratio <= spec.equilibrium_ratio)
        if converged or self.consolidation_steps >= spec.consolidation_steps_max:
            sim.set_wall_control(None)
            sim.set_wall_velocity(np.zeros(4))
            width, height = self._lengths()
            self.height_ref, self.width_ref = height, width
            self.porosity_consolidated = measure.porosity(self.solid_area, height, width)
            self.consolidation_converged = converged
            events.append(Event("consolidated", sim.step_count, stress_error=err, ratio=ratio))
            self._shear = dict(t_start=sim.time, next_record=spec.record_strain, eps=0.0)
            events += self._record()
            self._enter("shear")
        return events

    def _shear_interval(self) -> list[Event]:
        spec, sim, sh = self.spec, self.simulation, self._shear
        events = []
        if sh["eps"] < spec.max_strain - 1e-12:
            # steps to the next record strain at full speed (the ramp only slows it), a whole
            # number of servo intervals
            per_step = spec.strain_rate * sim.dt
            steps = max(spec.servo_interval, int(round((sh["next_record"] - sh["eps"]) / per_step)))
            steps = int(math.ceil(steps / spec.servo_interval)) * spec.servo_interval
            # ... but never past max_strain: the platens stop within one step of it (the
            # in-step servo updates at multiples of the interval, whatever a chunk's length)
            to_end = max(1, int(math.ceil((spec.max_strain - sh["eps"]) / per_step - 1e-9)))
            steps = min(steps, to_end)
            sim.run(steps)
            self.shear_steps += steps
            self._check_box()
            _width, height = self._lengths()
            sh["eps"] = (self.height_ref - height) / self.height_ref
            if sh["eps"] + 1e-12 >= min(sh["next_record"], spec.max_strain):
                events += self._record()
                sh["next_record"] += spec.record_strain
                sim.dt = min(sim.dt, spec.safety * sim.critical_dt())
        if sh["eps"] >= spec.max_strain - 1e-12:
            self._enter("done")
            events.append(Event("done", sim.step_count))
        return events

    def run(self, *, until: str = "done", on_event=None, stop=None) -> list[Event]:
        """Advance until ``phase`` is ``until`` ("shear": the end of consolidation; "done").
        ``on_event(event)`` is called for each event; ``stop()`` returning True ends early (the
        run stays resumable). Returns the events."""
        self._live()
        if until not in PHASES[1:]:
            raise ValueError(f"until={until!r} must be 'shear' or 'done'")
        out = []
        while PHASES.index(self.phase) < PHASES.index(until):
            events = self.advance()
            out += events
            if on_event:
                for event in events:
                    on_event(event)
            if stop and stop():
                break
        return out

    def consolidate(self, *, on_event=None) -> Consolidation:
        """Run the consolidation to its end (see the module docstring)."""
        events = self.run(until="shear", on_event=on_event)
        checks = [e for e in events if e.kind == "consolidated"]
        last = checks[-1] if checks else None
        return Consolidation(converged=self.consolidation_converged, steps=self.consolidation_steps,
                             stress_error=last.stress_error if last is not None and last.stress_error is not None
                             else self.stress_errors(),
                             ratio=last.ratio if last else math.nan,
                             porosity=self.porosity_consolidated)

    def shear(self, *, on_event=None, stop=None) -> History:
        """Shear to ``max_strain`` (consolidating first if that is still to do)."""
        self.run(on_event=on_event, stop=stop)
        return self.history()

    # -- checkpoints -------------------------------------------------------------------------
    def _meta(self) -> dict:
        s = self.sample
        sample = None if s is None else dict(
            spec=asdict(s.spec), particle_count=s.particle_count, clump_count=s.clump_count,
            disc_count=s.disc_count, porosity=s.porosity, alpha=s.alpha,
            mean_discs_per_clump=s.mean_discs_per_clump, settle_ratio=s.settle_ratio,
            generation_steps=s.generation_steps, generation_time=s.generation_time,
            circle_area=s.circle_area)
        return dict(protocol=asdict(self.spec), sample=sample, phase=self.phase,
                    mean_diameter=self.mean_diameter, density=self.density,
                    height_ref=self.height_ref, width_ref=self.width_ref,
                    porosity_consolidated=self.porosity_consolidated,
                    consolidation_steps=self.consolidation_steps, shear_steps=self.shear_steps,
                    consolidation_converged=self.consolidation_converged,
                    wall_time=self.wall_time, rows=self.rows, shear_state=self._shear,
                    inertial_warned=self.inertial_warned)

    def save_checkpoint(self, path, *, meta: dict | None = None) -> Path:
        """Write the whole run (world, contact history, protocol state, history rows) to
        ``path`` (a plain numpy ``.npz``); ``BiaxialRun.resume(path)`` continues it. ``meta``:
        the caller's JSON-able entries (e.g. a run fingerprint) merged into the saved meta, read
        back with ``checkpoint.meta_of(checkpoint.load(path))``."""
        return checkpoint.save(path, self.simulation, {**(meta or {}), **self._meta()})

    @classmethod
    def resume(cls, path) -> BiaxialRun:
        """The run saved at ``path``, continuing bit for bit (its rows so far included)."""
        data = checkpoint.load(path)
        meta = checkpoint.meta_of(data)
        simulation = checkpoint.restore(data)
        sample = None
        if meta["sample"] is not None:
            info = dict(meta["sample"])
            sspec = dict(info.pop("spec"))
            sspec["material"] = Material(**sspec["material"])
            if "sizes" in sspec:   # a checkpoint from before sizes could be chosen has none
                sspec["sizes"] = SizeDistribution.from_dict(sspec["sizes"])
            sample = Sample(spec=SampleSpec(**sspec), description=simulation.description, **info)
        self = cls.__new__(cls)
        self._setup(sample, BiaxialSpec(**meta["protocol"]), simulation,
                    meta["mean_diameter"], meta["density"])
        for k in ("height_ref", "width_ref", "porosity_consolidated", "consolidation_steps",
                  "shear_steps", "consolidation_converged", "wall_time"):
            setattr(self, k, meta[k])
        self.rows = [dict(r) for r in meta["rows"]]
        self._shear = meta["shear_state"]
        self.inertial_warned = bool(meta.get("inertial_warned", False))
        self._enter(meta["phase"])
        return self

    # -- results ----------------------------------------------------------------------------
    def summary(self, sample_id: str) -> dict:
        """The per-sample summary (``taichidem.record.summary.SUMMARY_FIELDS``; every
        dimensional field carries its unit in its name)."""
        peaks = measure.peak_summary(self.rows) if self.rows else {}
        s = self.sample
        generation_time = s.generation_time if s else 0.0
        nan = math.nan
        return dict(id=sample_id, edges=s.spec.edges if s else int(np.max(self.simulation.description.body_edges)),
                    particles=self.simulation.description.body_count,
                    discs=self.simulation.description.disc_count, alpha=s.alpha if s else nan,
                    porosity_generated=s.porosity if s else nan,
                    porosity_consolidated=self.porosity_consolidated,
                    peak_q_Pa=peaks.get("peak_q", nan), peak_phi_deg=peaks.get("peak_phi", nan),
                    eps_a_at_peak=peaks.get("eps_a_at_peak", nan),
                    max_contraction=peaks.get("max_contraction", nan),
                    final_eps_v=peaks.get("final_eps_v", nan),
                    inertial_number=peaks.get("max_inertial_number", nan),
                    steps=int(self.simulation.step_count), wall_time_s=self.wall_time + generation_time,
                    generation_time_s=generation_time, simulation_time_s=self.wall_time,
                    steps_per_s=int(self.simulation.step_count) / self.wall_time if self.wall_time > 0 else nan,
                    consolidation_steps=self.consolidation_steps, shear_steps=self.shear_steps,
                    dt_s=self.simulation.dt, strain_rate_per_s=self.spec.strain_rate,
                    max_strain=self.spec.max_strain,
                    element_size_m=s.spec.element_size if s else nan,
                    seed=s.spec.seed if s else None,
                    consolidation_converged=self.consolidation_converged)

    def destroy(self):
        """Give the fields back. Afterwards ``advance``, ``run``, ``consolidate``, ``shear``,
        ``stress_errors`` and ``save_checkpoint`` raise RuntimeError; ``rows``, ``history()``
        and ``summary()`` stay readable."""
        self._destroyed = True
        self.simulation.destroy()
