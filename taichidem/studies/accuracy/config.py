"""The accuracy study's settings and the container of its results.

Owns: the six knobs and the biaxial app's defaults (``KNOBS``, ``DEFAULTS``, ``KNOB_TITLES``),
the study sizes (``StudyConfig``, ``CONFIGS``: tiny for tests, quick, full), the constants of the
collision test and of the stability criteria, and ``Study`` (rows, curves, facts) with its pickle
for ``--replot`` (``save_study``, ``load_study``). No Taichi, no numerics beyond the default
check. What each knob measures: docs/accuracy.md.
"""
from __future__ import annotations

import pickle
from dataclasses import dataclass, field, replace
from pathlib import Path

from taichidem.paper import ELEMENT_SIZE
from taichidem.record.files import atomic_write

KNOBS = ("element_size", "time_step", "strain_rate", "precision", "skin", "representation")
"""The six knobs, in report order (the ``knob`` column of accuracy.csv)."""

REPRESENTATION, CLUMP = "representation", "clump"
"""The sixth knob's name and its default setting (the other settings: a disc's mu_r, a float)."""

DEFAULTS = dict(element_size=ELEMENT_SIZE, time_step=0.5, strain_rate=0.5, precision="f64", skin=0.2,
                representation=CLUMP)
"""The biaxial app's defaults: h [m], dt / critical dt, axial strain rate [1/s], precision,
Verlet skin / largest disc radius, a particle as a clump of discs (the other representation:
one disc with rolling resistance mu_r, a float)."""

KNOB_TITLES = {"element_size": "element size h", "time_step": "time step / critical",
               "strain_rate": "axial strain rate", "precision": "precision",
               "skin": "neighbour skin / r_max", "representation": "particle representation"}


@dataclass(frozen=True)
class StudyConfig:
    """One size of the study. Lengths in metres, rates in 1/s."""
    name: str
    width: float                     # box of the biaxial sample
    height: float
    max_strain: float                # axial strain at the end of each shear
    record_strain: float             # history row interval (peak q is read on these rows)
    element_sizes: tuple             # h sweep [m]; the finest is the reference
    strain_rates: tuple              # [1/s]; the slowest is the reference
    safeties: tuple                  # biaxial runs at dt = safety x critical; smallest = reference
    dt_fractions: tuple              # collision ensemble; the smallest is the overlap reference
    stability_fractions: tuple       # packing stability test
    stability_steps: int
    skins: tuple                     # skin / r_max
    seeds: int = 1                   # default number of seeds (1..seeds)
    max_seeds: int = 0               # add seeds up to this many while a setting is open (0: none)
    edges: int = 6                   # hexagons: the middle of the paper's shapes
    shape_polygons: int = 4          # polygons per edge count (4, 6, 8) for the shape error
    collision_pairs: int = 8
    bench_discs: int = 4000          # benchmark packing for f32/f64 speed (0: the study sample)
    bench_steps: int = 300           # steps per timed run
    bench_rounds: int = 10           # alternating timed runs f64, f32, f64, f32, ...
    growth_stages: int = 40          # sample generation (SampleSpec); smaller only in tiny
    growth_steps: int = 150
    settle_steps_max: int = 20000
    check_every: int = 5             # brute-force contact check every this many history rows
    skin_biaxial: bool = True        # also shear the sample with each skin (contacts, peak q)
    timing_steps: int = 500          # interleaved timing (time per step of each world): steps per run
    timing_rounds: int = 10          # ... and rounds
    precision_biaxial: bool = True   # the precision workers also shear the sample
    timing_repeat: bool = True       # time the default world twice (the timing noise floor)
    representation_timing: bool = True   # time the representations' worlds (else: their single runs)
    restitutions: tuple = (0.9, 0.5, 0.1)                    # damped head-on collision: e
    contact_steps: tuple = (5, 8, 12, 16, 25, 40, 70, 100)   # ... dt = t_c / N, steps per contact
    contact_phases: int = 7          # ... start phases (contact begins k / phases into a step)
    check_box: tuple = (0.3, 0.6)    # the element-size check at the paper's box (paper_box): its box
    check_seeds: int = 0             # ... and its seeds (the study's first ones; 0: no check)


CONFIGS = {
    # smoke test of the whole pipeline (tests/test_accuracy.py): every knob, tiny numbers
    "tiny": StudyConfig(
        name="tiny", width=0.05, height=0.1, max_strain=0.004, record_strain=0.001,
        element_sizes=(0.006, 0.003), strain_rates=(1.0, 0.5), safeties=(0.5, 1.0),
        dt_fractions=(0.05, 0.5, 2.0), stability_fractions=(0.5, 3.0), stability_steps=200,
        skins=(0.1, 0.2), seeds=1, shape_polygons=1, collision_pairs=2,
        bench_discs=0, bench_steps=50, bench_rounds=2,
        growth_stages=6, growth_steps=60, settle_steps_max=1000, check_every=2,
        skin_biaxial=False, timing_steps=100, timing_rounds=1, precision_biaxial=False,
        timing_repeat=False, restitutions=(0.5,), contact_steps=(8, 16), contact_phases=2,
        check_box=(0.06, 0.12), check_seeds=1),
    "quick": StudyConfig(
        name="quick", width=0.06, height=0.12, max_strain=0.05, record_strain=0.001,
        element_sizes=(0.006, 0.0045, 0.003, 0.002, 0.0015),
        strain_rates=(4.0, 2.0, 1.0, 0.5, 0.25), safeties=(0.25, 0.5, 0.8, 1.0),
        dt_fractions=(0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8),
        stability_fractions=(0.5, 0.8, 1.0, 1.2, 1.5, 2.0, 3.0), stability_steps=1000,
        skins=(0.05, 0.1, 0.2, 0.4, 0.8), seeds=2, shape_polygons=3, collision_pairs=8,
        bench_discs=4000, bench_steps=300, bench_rounds=6, timing_rounds=6,
        # under 3 minutes: each timed world compiles its kernels (about 7 s), so fewer worlds; the
        # f32 shear, the noise floor and the representations' timing are the full study's
        precision_biaxial=False, timing_repeat=False, representation_timing=False),
    # issue 28: samples of 500 clumps or more, h down to 1 mm, the time step and the rate towards
    # 0, at least 10 seeds and more until every setting is resolved or bounded
    "full": StudyConfig(
        name="full", width=0.22, height=0.44, max_strain=0.08, record_strain=0.001,
        element_sizes=(0.006, 0.0045, 0.003, 0.002, 0.0015, 0.001),
        strain_rates=(4.0, 2.0, 1.0, 0.5, 0.25, 0.125), safeties=(0.125, 0.25, 0.5, 0.8, 1.0),
        dt_fractions=(0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8),
        stability_fractions=(0.5, 0.8, 1.0, 1.2, 1.5, 2.0, 3.0), stability_steps=2000,
        skins=(0.05, 0.1, 0.2, 0.4, 0.8), seeds=10, max_seeds=40, shape_polygons=6, collision_pairs=12,
        bench_discs=16000, bench_steps=200, bench_rounds=10, check_seeds=3),
}

COLLISION_SPEED = 1.0        # each clump's approach speed [m/s] (relative 2 m/s)
COLLISION_DIAMETER = 0.015   # circumscribed diameter of the collision hexagons [m] (paper mean)
COLLISION_GAP = 2e-4         # initial gap between the nearest discs of a pair [m]
DAMPED_DIAMETER = 0.010      # the damped head-on collision: two equal discs [m]
UNSTABLE_ENERGY = 0.1        # collision: |energy error| above this (or non-finite) = unstable
UNSTABLE_KINETIC = 0.01      # packing: kinetic / initial elastic energy above this = unstable
# (stable runs stay near 1e-5; unstable ones reach 0.05 to inf within 1000 steps)


#: the rows of a check that varies a knob, under a name of its own (``paper_box``: the element size)
CHECKS = {"paper_box": "element_size"}


def is_default(knob, value) -> bool:
    """Whether ``value`` is the biaxial app's default of ``knob`` (or of the knob a check of
    ``CHECKS`` varies; floats to 1e-9 relative)."""
    d = DEFAULTS[CHECKS.get(knob, knob)]
    return value == d if isinstance(d, str) else bool(abs(float(value) - d) <= 1e-9 * abs(d))


@dataclass
class Study:
    """Rows (one dict per knob setting, per seed or aggregated: seed == "all"), curves for the
    figures, and facts for the report."""
    config: StudyConfig
    seeds: tuple
    threads: int | None = 2
    rows: list = field(default_factory=list)
    curves: dict = field(default_factory=dict)
    facts: dict = field(default_factory=dict)
    log: object = print

    def add(self, knob, value, **kw):
        row = dict(knob=knob, value=value, default=is_default(knob, value), **kw)
        self.rows.append(row)
        return row

    def select(self, knob, **match) -> list[dict]:
        """The rows of ``knob`` whose fields equal ``match`` (e.g. seed="all"), in order."""
        return [r for r in self.rows
                if r["knob"] == knob and all(r.get(k) == v for k, v in match.items())]


def save_study(study: Study, path) -> Path:
    """Pickle the study's data (config, seeds, rows, curves, facts) for ``--replot``, atomically
    (``taichidem.record.files.atomic_write``)."""
    data = dict(config=study.config, seeds=study.seeds, threads=study.threads, rows=study.rows,
                curves=study.curves, facts={k: v for k, v in study.facts.items()})
    with atomic_write(path) as f:
        pickle.dump(data, f)
    return Path(path)


def load_study(path) -> Study:
    """A Study from ``save_study``'s file (its report and figures, or parts added to it). The
    file of an older version lacks the settings added since: they are this version's of the
    same configuration (``CONFIGS[name]``), the file's own settings kept."""
    with open(path, "rb") as f:
        data = pickle.load(f)
    config = data["config"]
    if config.name in CONFIGS:
        config = replace(CONFIGS[config.name], **vars(config))
    return Study(config=config, seeds=data["seeds"], threads=data["threads"], rows=data["rows"],
                 curves=data["curves"], facts=data["facts"])
