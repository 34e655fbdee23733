"""The spatial order of bodies: the one order in which the builder lays out a sample
(``WorldBuilder.finalize(spatial_sort=True)``) and the engine re-sorts a running one
(``taichidem.engine.order``), so that a sweep over the discs touches memory in order.

Owns: ``row_order`` and ``discs_in_order`` (where each disc goes when the bodies are put in an
order). Nothing here imports Taichi.
"""
import numpy as np


def discs_in_order(body_disc_start: np.ndarray, body_order: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bodies in ``body_order`` (old indices, in their new order), each body's discs kept
    together in their order: (the new body_disc_start, int64; the old index of each new disc,
    int64)."""
    start = np.asarray(body_disc_start, np.int64)
    counts = np.diff(start)[body_order]
    new_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return new_start, np.repeat(start[body_order] - new_start[:-1], counts) + np.arange(int(new_start[-1]))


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
