"""The accuracy-vs-time study: what each accuracy knob of a biaxial run (element size h, time
step, strain rate, precision f64/f32, neighbour-list skin, particle representation) costs in wall
time and buys in accuracy.

Owns: the package's public names (those the app and tests/test_accuracy.py use), re-exported
from the modules that hold them: ``config`` (the knobs, the defaults, the study sizes, the
``Study`` of rows, curves and facts), ``metrics`` (the measures that need no Taichi: shape
errors, brute-force contacts, curve difference), one module per knob (``element_size``,
``time_step`` with the damped collision, also alone: ``run_damped_study``, ``strain_rate``,
``precision``: each precision in a spawned process of its own, ``skin``, ``representation``),
the runs they share (``runs``) and their per-seed rows (``rows``), ``study`` (the study that
chains them: the samples and shears as tasks of ``taichidem.studies.ensemble``, ``tasks``) and
``report`` (CSV, Markdown, figures).
``python -m taichidem.apps.accuracy`` composes them; the full study's report is docs/accuracy.md.
"""
from taichidem.studies.accuracy.config import CONFIGS, KNOBS, Study, StudyConfig, load_study, save_study
from taichidem.studies.accuracy.figures import write_figures
from taichidem.studies.accuracy.metrics import (
    brute_force_contacts,
    clump_shape_error,
    curve_difference,
    mesh_area_error,
    polygon_outline_error,
)
from taichidem.studies.accuracy.report import (
    default_sentences,
    resolution_lines,
    write_csv,
    write_markdown,
)
from taichidem.studies.accuracy.runs import shape_error_sweep, shape_polygons
from taichidem.studies.accuracy.store import RunStore
from taichidem.studies.accuracy.study import PARTS, add_parts, converged, resolution, run_study
from taichidem.studies.accuracy.tasks import StudyTask, run_study_task
from taichidem.studies.accuracy.time_step import damped_collision_sweep, run_damped_study

__all__ = [
    "CONFIGS",
    "KNOBS",
    "PARTS",
    "RunStore",
    "Study",
    "StudyConfig",
    "StudyTask",
    "add_parts",
    "brute_force_contacts",
    "clump_shape_error",
    "converged",
    "curve_difference",
    "damped_collision_sweep",
    "default_sentences",
    "load_study",
    "mesh_area_error",
    "polygon_outline_error",
    "resolution",
    "resolution_lines",
    "run_damped_study",
    "run_study",
    "run_study_task",
    "save_study",
    "shape_error_sweep",
    "shape_polygons",
    "write_csv",
    "write_figures",
    "write_markdown",
]
