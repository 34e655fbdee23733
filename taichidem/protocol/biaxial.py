"""The biaxial test protocol: isotropic servo consolidation, then strain-controlled shearing.

Owns: ``BiaxialSpec`` (confining stress, strain rate, final strain, servo settings, stop rules,
recording interval), the consolidation loop (all four walls servo to sigma_0 until every wall is
within ``stress_tolerance`` of its target and the assembly is in equilibrium: PFC's mean
unbalanced-force ratio below ``equilibrium_ratio``), and the shearing loop (platens approach at
the axial strain rate with a short start-up ramp, lateral walls servo at sigma_0), recording a
history row every ``record_strain`` of axial strain to ``history.csv`` (flushed row by row).

The servo runs inside the step (``taichidem.engine.WallControl``) every ``servo_interval``
steps: wall speed G (F_target - F) with G = alpha_s / (K_c * servo_interval * dt), capped at
``velocity_max`` - the law of ``taichidem.servo.WallServo``, which a test holds equal to it - so
a run of many steps is one kernel launch whatever the servo interval.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from taichidem.protocol import measure
from taichidem import paper
from taichidem.record.history import HistoryWriter
from taichidem.engine import WallControl
from taichidem.protocol.preparation import Sample, unbalanced_ratio
from taichidem.scene.validate import check_range
from taichidem.protocol.servo import StrainControl, WallServo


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


def coordination_number(stepper) -> float:
    """Mean particle-particle contacts per particle (a clump pair touching at several disc pairs
    counts once)."""
    c = stepper.contacts()
    if c["body_i"].size == 0:
        return 0.0
    pairs = np.unique(np.stack([np.minimum(c["body_i"], c["body_j"]),
                                np.maximum(c["body_i"], c["body_j"])], axis=1), axis=0)
    return 2.0 * pairs.shape[0] / stepper.w.body_count


class BiaxialRun:
    """One sample through consolidation and shearing. Build it, then call ``consolidate()`` and
    ``shear()``; ``progress(phase, info)`` is called after every check/record."""

    def __init__(self, sample: Sample, spec: BiaxialSpec, *, history_path=None, progress=None,
                 checkpoint_path=None, checkpoint_rows=10):
        from taichidem.engine import Stepper
        from taichidem.engine import World
        desc = sample.description.with_options(local_damping=spec.local_damping)
        world = World(desc)
        stepper = Stepper(world, safety=spec.safety)
        self._setup(sample, spec, world, stepper, history_path, progress, checkpoint_path, checkpoint_rows)

    def _setup(self, sample, spec, world, stepper, history_path, progress, checkpoint_path, checkpoint_rows):
        self.sample = sample
        self.spec = spec
        self.world = world
        self.stepper = stepper
        self.progress = progress
        self.history_path = history_path
        self.checkpoint_path = checkpoint_path
        self.checkpoint_rows = int(checkpoint_rows)
        self.rows: list[dict] = []
        self.solid_area = float(np.sum(world.desc.body_area))
        self.mean_diameter = 0.5 * (sample.spec.diameter_min + sample.spec.diameter_max)
        self.density = sample.spec.material.density
        self.height_ref = self.width_ref = None
        self.porosity_consolidated = math.nan
        self.consolidation_steps = 0
        self.consolidation_converged = False
        self.shear_steps = 0
        self.wall_time = 0.0
        self._shear_state = None
        self.servos = [WallServo(target_stress=spec.confining_stress, gain_factor=spec.gain_factor,
                                 velocity_max=spec.velocity_max) for _ in range(4)]

    # -- helpers ---------------------------------------------------------
    def _lengths(self):
        xl, xr, yb, yt = self.stepper.wall_sums()["position"]
        return xr - xl, yt - yb

    def stress_errors(self) -> np.ndarray:
        sums = self.stepper.wall_sums()
        width, height = self._lengths()
        return np.array([self.servos[wi].stress_error(float(sums["force"][wi]),
                                                      height if wi < 2 else width) for wi in range(4)])

    def _control(self, walls, *, platen_speed=None, start_time=0.0, ramp_time=0.0) -> WallControl:
        """The step's wall control: ``walls`` servoed at sigma_0, the platens strain-controlled
        if ``platen_speed`` [m/s] is given (every other wall at rest)."""
        spec = self.spec
        servo = self.servos[0]
        return WallControl(servo=tuple(walls), target_stress=servo.target_stress,
                           gain_factor=servo.gain_factor, velocity_max=servo.velocity_max,
                           approach_speed=servo.approach_speed, interval=spec.servo_interval,
                           platen_speed=platen_speed, start_time=start_time, ramp_time=ramp_time)

    # -- consolidation ---------------------------------------------------
    def consolidate(self) -> dict:
        """Servo all four walls to sigma_0 until every wall is within tolerance and the
        unbalanced-force ratio is below the equilibrium ratio (checked every check_interval)."""
        t0 = time.perf_counter()
        spec = self.spec
        steps = 0
        ok = False
        self.stepper.set_wall_velocity(np.zeros(4))
        self.stepper.set_wall_control(self._control((0, 1, 2, 3)))
        while steps < spec.consolidation_steps_max:
            self.stepper.run(spec.check_interval)
            steps += spec.check_interval
            self.stepper.dt = min(self.stepper.dt, spec.safety * self.stepper.critical_dt())
            err = self.stress_errors()
            ratio = unbalanced_ratio(self.stepper)
            if self.progress:
                self.progress("consolidate", dict(steps=steps, stress_error=float(np.max(np.abs(err))),
                                                  ratio=ratio))
            if np.all(np.abs(err) <= spec.stress_tolerance) and ratio <= spec.equilibrium_ratio:
                ok = True
                break
        self.consolidation_steps = steps
        self.stepper.set_wall_control(None)
        self.stepper.set_wall_velocity(np.zeros(4))
        width, height = self._lengths()
        self.height_ref, self.width_ref = height, width
        self.porosity_consolidated = measure.porosity(self.solid_area, height, width)
        self.consolidation_converged = ok
        self.wall_time += time.perf_counter() - t0
        if self.checkpoint_path:
            self.save_checkpoint()
        return dict(converged=ok, steps=steps, stress_error=self.stress_errors().tolist(),
                    ratio=unbalanced_ratio(self.stepper), porosity=self.porosity_consolidated)

    # -- shearing ----------------------------------------------------------
    def _row(self, strain_rate):
        e = self.stepper.energy()
        sums = self.stepper.wall_sums()
        return measure.history_row(
            step=int(self.stepper.step_count), time=float(self.stepper.time),
            wall_position=self.world.box(), wall_force=np.maximum(sums["force"], 0.0),
            height_ref=self.height_ref, width_ref=self.width_ref, solid_area=self.solid_area,
            coordination=coordination_number(self.stepper), kinetic_energy=e["kinetic"],
            strain_rate=strain_rate, mean_diameter=self.mean_diameter, density=self.density,
            target_lateral_stress=self.spec.confining_stress)

    def shear(self, *, stop=None) -> list[dict]:
        """Shear to max_strain; one history row every record_strain (first row at eps_a = 0).
        With a checkpoint path, the whole state is saved every ``checkpoint_rows`` rows; a run
        resumed from one (``BiaxialRun.resume``) continues bit for bit."""
        if self.height_ref is None:
            raise RuntimeError("consolidate() before shear()")
        t0 = time.perf_counter()
        spec = self.spec
        control = StrainControl(ramp_strain=spec.ramp_strain)
        h0 = self.height_ref
        resuming = self._shear_state is not None
        writer = HistoryWriter(self.history_path, measure.HISTORY_COLUMNS, append=resuming) \
            if self.history_path else None
        try:
            if not resuming:
                self._shear_state = dict(t_start=self.stepper.time, next_record=spec.record_strain, eps=0.0)
                self._emit(self._row(spec.strain_rate), writer)
            st = self._shear_state
            self.stepper.set_wall_velocity(np.zeros(4))
            self.stepper.set_wall_control(self._control(
                (0, 1), platen_speed=control.platen_speed(spec.strain_rate, h0),
                start_time=st["t_start"], ramp_time=control.ramp_time(spec.strain_rate)))
            while st["eps"] < spec.max_strain - 1e-12:
                # steps to the next record strain at full speed (the ramp only slows it)
                steps = max(spec.servo_interval, int(round(
                    (st["next_record"] - st["eps"]) / (spec.strain_rate * self.stepper.dt))))
                steps = int(math.ceil(steps / spec.servo_interval)) * spec.servo_interval
                self.stepper.run(steps)
                self.shear_steps += steps
                width, height = self._lengths()
                st["eps"] = (h0 - height) / h0
                if st["eps"] + 1e-12 >= st["next_record"]:
                    self._emit(self._row(spec.strain_rate), writer)
                    st["next_record"] += spec.record_strain
                    self.stepper.dt = min(self.stepper.dt, spec.safety * self.stepper.critical_dt())
                    if self.checkpoint_path and len(self.rows) % self.checkpoint_rows == 0:
                        self.save_checkpoint(extra_wall_time=time.perf_counter() - t0)
                if stop and stop():
                    raise KeyboardInterrupt
        finally:
            self.stepper.set_wall_control(None)
            self.stepper.set_wall_velocity(np.zeros(4))
            if writer:
                writer.close()
            self.wall_time += time.perf_counter() - t0
        return self.rows

    # -- checkpoints -------------------------------------------------------
    def _meta(self, extra_wall_time=0.0) -> dict:
        s = self.sample
        return dict(protocol=asdict(self.spec), sample_spec=asdict(s.spec),
                    sample=dict(particle_count=s.particle_count, clump_count=s.clump_count,
                                disc_count=s.disc_count, porosity=s.porosity, alpha=s.alpha,
                                mean_discs_per_clump=s.mean_discs_per_clump, settle_ratio=s.settle_ratio,
                                generation_steps=s.generation_steps, generation_time=s.generation_time,
                                circle_area=s.circle_area),
                    height_ref=self.height_ref, width_ref=self.width_ref,
                    porosity_consolidated=self.porosity_consolidated,
                    consolidation_steps=self.consolidation_steps, shear_steps=self.shear_steps,
                    consolidation_converged=self.consolidation_converged,
                    wall_time=self.wall_time + extra_wall_time, rows=len(self.rows),
                    shear_state=self._shear_state)

    def save_checkpoint(self, path=None, *, extra_wall_time=0.0):
        """Write the whole state (world, contact history, protocol) to ``path`` (default: the
        run's checkpoint path)."""
        from taichidem.record import checkpoint
        return checkpoint.save(path or self.checkpoint_path, self.stepper, self._meta(extra_wall_time))

    @classmethod
    def resume(cls, path, *, history_path=None, progress=None, checkpoint_rows=10):
        """A run continued from a checkpoint; history rows after the checkpoint are dropped from
        ``history_path`` (the continued run records them again, identically)."""
        from taichidem.record import checkpoint
        from taichidem.record.history import read_history
        from taichidem.protocol.preparation import Sample
        from taichidem.build.packing import SampleSpec
        from taichidem.scene.materials import Material
        data = checkpoint.load(path)
        meta = checkpoint.meta_of(data)
        sspec = dict(meta["sample_spec"])
        sspec["material"] = Material(**sspec["material"])
        world, stepper = checkpoint.restore(data)
        sample = Sample(spec=SampleSpec(**sspec), description=world.desc, **meta["sample"])
        self = cls.__new__(cls)
        self._setup(sample, BiaxialSpec(**meta["protocol"]), world, stepper, history_path, progress,
                    path, checkpoint_rows)
        for k in ("height_ref", "width_ref", "porosity_consolidated", "consolidation_steps",
                  "shear_steps", "consolidation_converged", "wall_time"):
            setattr(self, k, meta[k])
        self._shear_state = meta["shear_state"]
        if history_path is not None and meta["rows"] and Path(history_path).exists():
            h = read_history(history_path)
            keep = meta["rows"]
            self.rows = [{c: (int(h[c][i]) if c == "step" else float(h[c][i])) for c in h} for i in range(keep)]
            with HistoryWriter(history_path, measure.HISTORY_COLUMNS) as w:  # rewrite the kept rows
                for r in self.rows:
                    w.write(r)
        return self

    def _emit(self, row, writer):
        self.rows.append(row)
        if writer:
            writer.write(row)
        if self.progress:
            self.progress("shear", row)

    def summary(self, sample_id: str) -> dict:
        """The per-sample summary fields of docs/physics.md."""
        peaks = measure.peak_summary(self.rows) if self.rows else {}
        s = self.sample
        return dict(id=sample_id, edges=s.spec.edges, particles=s.particle_count, discs=s.disc_count,
                    alpha=s.alpha, porosity_generated=s.porosity,
                    porosity_consolidated=self.porosity_consolidated,
                    peak_q=peaks.get("peak_q", math.nan), peak_phi=peaks.get("peak_phi", math.nan),
                    eps_a_at_peak=peaks.get("eps_a_at_peak", math.nan),
                    max_contraction=peaks.get("max_contraction", math.nan),
                    final_eps_v=peaks.get("final_eps_v", math.nan),
                    inertial_number=peaks.get("max_inertial_number", math.nan),
                    steps=int(self.stepper.step_count), wall_time=self.wall_time + s.generation_time,
                    generation_time=s.generation_time, simulation_time=self.wall_time,
                    steps_per_s=int(self.stepper.step_count) / self.wall_time if self.wall_time > 0 else math.nan,
                    consolidation_steps=self.consolidation_steps, shear_steps=self.shear_steps,
                    dt=self.stepper.dt, strain_rate=self.spec.strain_rate,
                    max_strain=self.spec.max_strain, element_size=s.spec.element_size, seed=s.spec.seed,
                    consolidation_converged=self.consolidation_converged)

    def destroy(self):
        self.stepper.destroy()
        self.world.destroy()
