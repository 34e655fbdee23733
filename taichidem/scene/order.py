"""The spatial order of bodies: the one order in which the builder lays out a sample
(``WorldBuilder.finalize(spatial_sort=True)``) and the engine re-sorts a running one
(``taichidem.engine.order``), so that a sweep over the discs touches memory in order.

Owns: ``row_order``. Nothing here imports Taichi.
"""
import numpy as np


def row_order(position: np.ndarray, height: float, bottom: float) -> np.ndarray:
    """The indices of ``position`` (n, 2) in rows ``height`` high from ``bottom`` up, each row
    by x, ties in index order (stable): a sweep in this order finds its neighbours within a row
    or two of memory. By x within rows rather than by cell or along a Morton or Hilbert curve:
    at 99,294 discs the step ran at 2.2-2.3e7 disc-steps/s in this order against 1.8e7 by
    cells, 1.6e7 Morton and 1.45e7 Hilbert (docs/performance.md, "Memory order"). Non-finite
    positions count as 0; rows below ``bottom`` as the first."""
    p = np.nan_to_num(np.asarray(position, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    row = np.clip(np.floor((p[:, 1] - bottom) / height), 0, 2 ** 40).astype(np.int64)
    return np.lexsort((p[:, 0], row))
