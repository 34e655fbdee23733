"""Memory order: where each body and disc of the user's numbering sits in the fields.

Owns: ``Layout`` - the permutation between the user's body and disc indices (the description's,
``insert``'s and ``remove``'s; every array the engine hands out or takes) and the fields' order,
which ``Simulation`` re-sorts along the contact grid's cells every ``reorder_every`` neighbour
rebuilds so that a sweep over the discs touches memory in order (docs/performance.md, "Memory
order") - with the moves of per-body and per-disc arrays and of neighbour rows between the two
numberings; ``cell_order`` (the new order: a function of the body positions, stable); and
``far_share`` (how far an order has strayed from another), ``kept_order`` (an order after a
removal) and ``orient_rows`` (a list in user
indices turned to the side each pair's row takes in a given order).

A ``Layout`` that is the identity moves nothing (the arrays pass through unchanged), so a run
that never re-sorts takes the same steps as before the order existed.
"""

import numpy as np

from taichidem.scene.order import discs_in_order, row_order


class Layout:
    """``body_order[k]``: the user's index of the body in field row k (None: the identity);
    ``disc_order`` the same for discs (a body's discs stay contiguous, in their order)."""

    def __init__(self, body_disc_start: np.ndarray, body_order: np.ndarray | None = None):
        start = np.asarray(body_disc_start, np.int64)
        b = start.size - 1
        if body_order is not None:
            body_order = np.asarray(body_order, np.int64)
            if body_order.shape != (b,) or not np.array_equal(np.sort(body_order), np.arange(b)):
                raise ValueError(f"body_order: must be a permutation of the {b} body indices")
            if np.array_equal(body_order, np.arange(b)):
                body_order = None
        self.body_order = body_order
        self.user_start = start
        if body_order is None:
            self.start = start
            self.disc_order = None
            self.inv_body = self.inv_disc = None
            return
        self.start, disc_order = discs_in_order(start, body_order)
        n = int(self.start[-1])
        # int32: 8 bytes per disc for both maps
        self.disc_order = disc_order.astype(np.int32)
        self.inv_body = np.empty(b, np.int64)
        self.inv_body[body_order] = np.arange(b)
        self.inv_disc = np.empty(n, np.int32)
        self.inv_disc[self.disc_order] = np.arange(n, dtype=np.int32)

    @property
    def identity(self) -> bool:
        return self.body_order is None

    def kept(self, keep_b: np.ndarray) -> np.ndarray | None:
        """``kept_order`` of this layout's ``body_order`` (None: the identity)."""
        return None if self.body_order is None else kept_order(self.body_order, keep_b)

    def order_or_range(self) -> np.ndarray:
        """``body_order`` as an array (the identity spelt out)."""
        b = self.user_start.size - 1
        return np.arange(b, dtype=np.int64) if self.body_order is None else self.body_order.copy()

    # per-body / per-disc arrays (first axis) between the numberings
    def bodies_in(self, a):
        return a if self.body_order is None else np.asarray(a)[self.body_order]

    def bodies_out(self, a):
        return a if self.body_order is None else np.asarray(a)[self.inv_body]

    def discs_in(self, a):
        return a if self.disc_order is None else np.asarray(a)[self.disc_order]

    def discs_out(self, a):
        return a if self.disc_order is None else np.asarray(a)[self.inv_disc]

    def body_in(self, b: int) -> int:
        return int(b) if self.inv_body is None else int(self.inv_body[b])

    def body_out(self, b: int) -> int:
        return int(b) if self.body_order is None else int(self.body_order[b])

    def disc_out(self, d: int) -> int:
        return int(d) if self.disc_order is None else int(self.disc_order[d])

    def disc_body_in(self) -> np.ndarray:
        """The field rows' body of each field disc."""
        return np.repeat(np.arange(self.start.size - 1), np.diff(self.start))

    def rows_out(self, start, disc, *columns):
        """A neighbour list in field rows (row starts per field disc, neighbour field discs,
        per-row columns) in the user's numbering: each row keeps its owner and its place among
        that owner's rows, so ``rows_in`` gives back the same list."""
        return _renumber(start, disc, columns, self.disc_order)

    def rows_in(self, start, disc, *columns):
        """The inverse of ``rows_out``."""
        return _renumber(start, disc, columns, self.inv_disc)


def kept_order(body_order: np.ndarray, keep_b: np.ndarray) -> np.ndarray:
    """``body_order`` after removing the bodies not in ``keep_b`` (the user's mask): the kept
    bodies keep their rows' order and are renumbered in theirs."""
    order = np.asarray(body_order, np.int64)
    keep_b = np.asarray(keep_b, bool)
    return (np.cumsum(keep_b) - 1)[order[keep_b[order]]]


def _renumber(start, disc, columns, new_of_old):
    """The rows regrouped by their owners' new indices ``new_of_old[owner]`` (each owner's rows
    in their order), the neighbours renumbered the same way; None: unchanged."""
    if new_of_old is None:
        return (start, disc, *columns)
    start = np.asarray(start, np.int64)
    n = start.size - 1
    owner = new_of_old[np.repeat(np.arange(n), np.diff(start))]
    by = np.argsort(owner, kind="stable")
    counts = np.bincount(owner, minlength=n)
    new_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    new_disc = new_of_old[np.asarray(disc, np.int64)[by]].astype(np.int32)
    return (new_start, new_disc, *(np.asarray(c)[by] for c in columns))


def cell_order(position: np.ndarray, current: np.ndarray | None, origin, cell: float) -> np.ndarray:
    """The bodies (user indices) in rows of the contact grid's cells (bands ``cell`` high, from
    the bottom; positions clamped into the grid), each row by x, ties in their ``current`` order
    (the field rows' user indices; None: the identity): a function of the positions alone, so
    the same state gives the same order; the builder's ``spatial_sort`` is the same order
    (``taichidem.scene.order.row_order``)."""
    b = position.shape[0]
    cur = np.arange(b) if current is None else np.asarray(current, np.int64)
    return cur[row_order(np.asarray(position)[cur], cell, float(origin[1]))]


def far_share(now: np.ndarray, new: np.ndarray, rows: float) -> float:
    """The share of bodies whose field row in order ``now`` lies more than ``len / rows`` bodies
    (one of ``rows`` equal bands) from their place in order ``new``."""
    b = now.size
    if b == 0:
        return 0.0
    at_now, at_new = np.empty(b, np.int64), np.empty(b, np.int64)
    at_now[now], at_new[new] = np.arange(b), np.arange(b)
    return float(np.mean(np.abs(at_now - at_new) > b / max(rows, 1)))


def orient_rows(start, disc, shear, roll, image, layout: Layout, part_of: np.ndarray, half: bool):
    """A list in user indices with each pair's row on the side the list of ``layout``'s order
    puts it (a half list: at the lower field row, or at both ends across parts; a full list: at
    both ends), so a rebuild finds every pair's springs: the shear spring is the same from either
    side, the rolling spring and the image change sign. ``part_of``: the part of each field disc."""
    start = np.asarray(start, np.int64)
    n = start.size - 1
    u = np.repeat(np.arange(n), np.diff(start))
    v = np.asarray(disc, np.int64)
    img = np.zeros((u.size, 2), np.int64) if image is None else np.asarray(image, np.int64).reshape(-1, 2)
    # both directions of every row, each (owner, neighbour) pair once (the first given)
    ou, ov = np.concatenate([u, v]), np.concatenate([v, u])
    sh = np.concatenate([shear, shear])
    ro = np.concatenate([roll, -np.asarray(roll)])
    im = np.concatenate([img, -img])
    _, first = np.unique(ou * n + ov, return_index=True)
    ou, ov, sh, ro, im = ou[first], ov[first], sh[first], ro[first], im[first]
    inv = np.arange(n) if layout.inv_disc is None else layout.inv_disc
    a, b = inv[ou], inv[ov]
    keep = np.ones(a.size, bool) if not half else (b > a) | (part_of[a] != part_of[b])
    ou, ov, sh, ro, im = ou[keep], ov[keep], sh[keep], ro[keep], im[keep]
    counts = np.bincount(ou, minlength=n)   # np.unique sorted them by owner, then neighbour
    new_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    return new_start, ov.astype(np.int32), sh, ro, (None if image is None else im.astype(np.int32))
