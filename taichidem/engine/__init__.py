"""The engine: Taichi kernels and the objects that own them.

Owns (one job per module): ``runtime`` (the one ``ti.init``), ``fields`` (field slots in
capacity classes, reused from world to world), ``world`` (the model of a scene in a slot),
``state`` (everything a step changes, with a numpy round trip), ``neighbors`` (grid and Verlet
list), ``contact`` (contact laws as ti.funcs), ``walls`` (the one wall system: every wall's
contacts, control, sums and motion), ``step`` (the step kernels), ``simulation`` (the
one handle on a run: the model, the state it owns, kernel order, time step, wall control),
``settings`` (launch modes and the kernels that write a run's settings into its slot),
``control`` (the wall controller's settings), ``checks`` (what the step's own checks flag, as
errors and warnings), ``diagnostics`` (contacts, energy, critical step in numpy),
``errors`` (``SimulationError``, raised when a run's state is no longer physical).
Nothing here imports the protocol, record, show or apps layers; the package's names load on
first use (the numpy-only modules import no Taichi).
"""
import importlib as _importlib

# the public names, each loaded on first use: importing a numpy-only module of the engine
# (errors, checkpoint, results) does not start or import Taichi
_NAMES = {"SimulationError": "errors", "TunnellingWarning": "errors", "DomainWarning": "errors",
          "init": "runtime", "ensure_init": "runtime",
          "runtime_info": "runtime", "State": "state", "Simulation": "simulation",
          "WallControl": "control", "World": "world", "contact_tables": "world", "series": "world"}

__all__ = [
    "DomainWarning",
    "Simulation",
    "SimulationError",
    "State",
    "TunnellingWarning",
    "WallControl",
    "World",
    "compiled_kernel_count",
    "contact_tables",
    "ensure_init",
    "init",
    "runtime_info",
    "series",
]


def __getattr__(name):
    module = _NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'taichidem.engine' has no attribute {name!r}")
    value = getattr(_importlib.import_module(f"taichidem.engine.{module}"), name)
    globals()[name] = value
    return value


def compiled_kernel_count() -> int:
    """Compiled instances of every engine kernel in this process (one per field slot and
    compile-time argument set): a world that compiles nothing leaves it unchanged."""
    from taichidem.engine import neighbors, settings, state, step, walls, world
    total = 0
    for mod in (world, state, neighbors, step, settings, walls):
        for obj in vars(mod).values():
            kernel = getattr(obj, "_primal", None)
            total += len(getattr(kernel, "compiled_kernels", ()))
    return total
