"""The engine: Taichi kernels and the objects that own them.

Owns (one job per module): ``runtime`` (the one ``ti.init``), ``fields`` (field slots in
capacity classes, reused from world to world), ``world`` (the model of a scene in a slot),
``state`` (everything a step changes, with a numpy round trip), ``neighbors`` (grid and Verlet
list), ``contact`` (contact laws as ti.funcs), ``step`` (the step kernels), ``stepper`` (kernel
order, time step, wall control), ``diagnostics`` (contacts, energy, critical step in numpy).
Nothing here imports the protocol, record, show or apps layers.
"""
from .runtime import ensure_init, init, runtime_info
from .state import State
from .stepper import Stepper, WallControl
from .world import World, contact_tables, series

__all__ = ["init", "ensure_init", "runtime_info", "World", "State", "Stepper", "WallControl",
           "contact_tables", "series", "compiled_kernel_count"]


def compiled_kernel_count() -> int:
    """Compiled instances of every engine kernel in this process (one per field slot and
    compile-time argument set): a world that compiles nothing leaves it unchanged."""
    from . import neighbors, state, step, stepper, world
    total = 0
    for mod in (world, state, neighbors, step, stepper):
        for obj in vars(mod).values():
            kernel = getattr(obj, "_primal", None)
            total += len(getattr(kernel, "compiled_kernels", ()))
    return total
