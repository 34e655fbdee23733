"""Broad phase: the uniform grid and the Verlet neighbour list with its contact history.

Owns: the grid (counting sort: count, serial prefix sum, serial scatter, so the order of discs in
a cell is their index order whatever the thread count), the neighbour list (rows of disc i list
the discs j of other bodies with |x_j - x_i| < r_i + r_j + skin, in a fixed order: all of them
for the parallel step, which computes each pair from both sides; for the serial and parts steps
a half list - j > i, or j in another part - whose pairs within a part are computed once and added
to both discs, and whose pairs across parts are computed from both sides), the remap of
each row's shear history from the previous list at a rebuild (then the wall segments near each
disc, ``walls.find_near_segments``), and the export of the list to numpy.

The list has two buffers (``cur`` and ``1 - cur``): a rebuild writes the other one while it reads
the history from the current one, then they swap. ``serial`` (a compile-time switch) runs every
loop on one thread, as the batched step does.
"""

import numpy as np
import taichi as ti

from . import cell
from .walls import find_near_segments

I32 = ti.types.ndarray(dtype=ti.i32, ndim=1)
F64 = ti.types.ndarray(dtype=ti.f64, ndim=1)


@ti.func
def cell_of(s: ti.template(), x):
    o = s.grid_origin[None]
    h = s.cell_size[None]
    hx, hy = h, h
    nx, ny = s.grid_nx[None], s.grid_ny[None]
    p = x
    if ti.static(s.effects.periodic):  # the grid is the cell's; a position is wrapped into it
        p, _, _ = cell.wrapped(s, x)
        hx, hy = s.cell_h[None][0], s.cell_h[None][1]
    cx = ti.min(ti.max(ti.cast(ti.floor((p[0] - o[0]) / hx), ti.i32), 0), nx - 1)
    cy = ti.min(ti.max(ti.cast(ti.floor((p[1] - o[1]) / hy), ti.i32), 0), ny - 1)
    return cx, cy


@ti.func
def own_range(s: ti.template(), i):
    """Disc range d0..d1-1 of disc i's body (a body's discs are contiguous) and i's part."""
    d0, d1 = i, i + 1
    if ti.static(s.effects.clumps):
        b = s.disc_body[i]
        d0, d1 = s.body_disc_start[b], s.body_disc_start[b + 1]
    return d0, d1, s.disc_part[i]


@ti.func
def listed(s: ti.template(), half: ti.template(), i, j, d0, d1, pi):
    """Whether disc j gets a row of disc i (before the distance test): another body, not both
    bodies kinematic (a contact between two held or driven bodies moves nothing, so it is not a
    contact), and in a half list j > i or j in another part. Decided from indices first, loads
    only if needed."""
    ok = False
    if j < d0 or j >= d1:
        ok = True
        if ti.static(half):
            if j < i:
                ok = s.disc_part[j] != pi
        if ti.static(s.effects.kinematic):
            if ok:
                bi, bj = i, j
                if ti.static(s.effects.clumps):
                    bi, bj = s.disc_body[i], s.disc_body[j]
                if s.body_kinematic[bi] != 0 and s.body_kinematic[bj] != 0:
                    ok = False
    return ok


@ti.func
def sort_cells(s: ti.template(), serial: ti.template()):
    """Counting sort of the discs into the grid cells; counts the discs outside the grid."""
    n = s.disc_count[None]
    nx, ny = s.grid_nx[None], s.grid_ny[None]
    ti.loop_config(serialize=serial)
    for c in range(nx * ny):
        s.cell_count[c] = 0
    s.outside_count[None] = 0
    o, h = s.grid_origin[None], s.cell_size[None]
    ti.loop_config(serialize=serial)
    for i in range(n):
        x = s.disc_position[i]
        cx, cy = cell_of(s, x)
        ti.atomic_add(s.cell_count[cy * nx + cx], 1)
        if ti.static(not s.effects.periodic):
            if not (o[0] <= x[0] <= o[0] + nx * h and o[1] <= x[1] <= o[1] + ny * h):
                ti.atomic_add(s.outside_count[None], 1)  # clamped into a border cell: still exact
    # serial scan and scatter: cell contents in disc-index order, independent of threads
    s.cell_start[0] = 0
    ti.loop_config(serialize=True)
    for c in range(nx * ny):
        s.cell_start[c + 1] = s.cell_start[c] + s.cell_count[c]
        s.cell_fill[c] = s.cell_start[c]
    ti.loop_config(serialize=True)
    for i in range(n):
        cx, cy = cell_of(s, s.disc_position[i])
        c = cy * nx + cx
        s.cell_disc[s.cell_fill[c]] = i
        s.cell_fill[c] = s.cell_fill[c] + 1


@ti.func
def scan_disc(s: ti.template(), half: ti.template(), write: ti.template(), nbr: ti.template(),
              shear: ti.template(), i, old, new, k, capacity):
    """Disc i's rows, found through the 3 x 3 cells around it, in cell order: counted, or
    (``write``) written from row k on (while k < capacity) with the shear history of the same
    pair in buffer ``old``. Returns k plus the rows found. In a periodic cell the cells wrap
    (across the top and bottom shifted by D: ``cell``), and each row keeps its pair's image."""
    skin = s.skin[None]
    nx, ny = s.grid_nx[None], s.grid_ny[None]
    xi = s.disc_position[i]
    ri = s.disc_radius[i] + skin
    d0, d1, pi = own_range(s, i)
    cx, cy = cell_of(s, xi)
    o0, o1 = 0, 0
    if ti.static(write):
        o0, o1 = s.neighbor_start[old, i], s.neighbor_start[old, i + 1]
    for dy in ti.static(range(-1, 2)):
        uy = cy + dy
        cxr = cx   # the column of i in row uy's own frame
        if ti.static(s.effects.periodic):
            ky = 0
            if uy < 0:
                uy += ny
                ky = -1
            elif uy >= ny:
                uy -= ny
                ky = 1
            if ky != 0:  # the row across the boundary is shifted by ky D
                w, _, _ = cell.wrapped(s, xi)
                hx = s.cell_h[None][0]
                cxr = ti.cast(ti.floor((w[0] - ky * s.cell_shift[None] - s.cell_lo[None][0]) / hx), ti.i32)
                cxr = cxr - ti.cast(ti.floor(cxr / nx), ti.i32) * nx
        for dx in ti.static(range(-1, 2)):
            ux = cxr + dx
            if ti.static(s.effects.periodic):
                if ux < 0:
                    ux += nx
                elif ux >= nx:
                    ux -= nx
            if 0 <= ux < nx and 0 <= uy < ny:
                c = uy * nx + ux
                for q in range(s.cell_start[c], s.cell_start[c + 1]):
                    j = s.cell_disc[q]
                    if listed(s, half, i, j, d0, d1, pi):
                        d = s.disc_position[j] - xi
                        code = j
                        if ti.static(s.effects.periodic):
                            kx, ky = cell.image_of(s, d)
                            d -= cell.shift_of(s, kx, ky)
                            code = cell.encode(j, kx, ky)
                        reach = ri + s.disc_radius[j]
                        if d.dot(d) < reach * reach:
                            if ti.static(write):
                                if k < capacity:
                                    nbr[new, k] = code
                                    if ti.static(s.effects.friction or s.effects.rolling):
                                        h, hr = 0.0, 0.0
                                        for p in range(o0, o1):
                                            jp = nbr[old, p]
                                            if ti.static(s.effects.periodic):
                                                jp = jp & cell.DISC_MASK
                                            if jp == j:
                                                h = shear[old, p]
                                                if ti.static(s.effects.rolling):
                                                    hr = shear[2 + old, p]
                                        shear[new, k] = h
                                        if ti.static(s.effects.rolling):
                                            shear[2 + new, k] = hr
                            k += 1
    return k


@ti.kernel
def count_rows(s: ti.template(), serial: ti.template(), half: ti.template(), new: ti.i32) -> ti.i32:
    """Sort discs into cells and count each disc's rows into buffer ``new``; returns the total.
    ``half``: list j for disc i only if j > i or j is in another part (see module docstring)."""
    sort_cells(s, serial)
    n = s.disc_count[None]
    ti.loop_config(serialize=serial)
    for i in range(n):
        s.neighbor_count[i] = scan_disc(s, half, False, s.neighbor_disc, s.neighbor_shear, i, 0, 0, 0, 0)
    s.neighbor_start[new, 0] = 0
    ti.loop_config(serialize=True)
    for i in range(n):
        s.neighbor_start[new, i + 1] = s.neighbor_start[new, i] + s.neighbor_count[i]
    s.neighbor_total[None] = s.neighbor_start[new, n]
    return s.neighbor_total[None]


@ti.kernel
def fill_rows(s: ti.template(), serial: ti.template(), half: ti.template(), nbr: ti.template(),
              shear: ti.template(), ws: ti.template(), old: ti.i32, new: ti.i32, capacity: ti.i32) -> ti.i32:
    """Write the rows into buffer ``new``, each row's shear history taken from the same disc
    pair in buffer ``old`` (0 for a new pair); then the wall candidates and the build positions
    the skin test measures from. Parallel: at the offsets ``count_rows`` counted. Serial: the
    cells are sorted here and the rows written one after the other in one pass (no counting
    pass), up to ``capacity``. Returns the rows the list needs (more than ``capacity``: nothing
    else was changed, grow the list and call again)."""
    n = s.disc_count[None]
    if ti.static(serial):
        sort_cells(s, serial)
        s.neighbor_total[None] = 0
    ti.loop_config(serialize=serial)
    for i in range(n):
        k = s.neighbor_start[new, i]
        if ti.static(serial):
            k = s.neighbor_total[None]
            s.neighbor_start[new, i] = k
        k = scan_disc(s, half, True, nbr, shear, i, old, new, k, capacity)
        if ti.static(serial):
            s.neighbor_total[None] = k
    total = s.neighbor_total[None]
    if ti.static(serial):
        s.neighbor_start[new, n] = total
    if total <= capacity:
        finish_build(s, ws)
    return total


@ti.func
def finish_build(s: ti.template(), ws: ti.template()):
    n = s.disc_count[None]
    ti.loop_config(serialize=True)
    for i in range(n):
        s.disc_build_position[i] = s.disc_position[i]
    # the discs near each wall segment: discs move at most skin/2 and walls at most skin/2
    # before the next rebuild, so a disc farther than r + skin from a segment cannot touch it
    find_near_segments(s, ws)


@ti.kernel
def export_rows(s: ti.template(), nbr: ti.template(), shear: ti.template(), cur: ti.i32,
                start: I32, disc: I32, sh: F64, roll: F64):
    """Buffer ``cur`` into numpy: row starts, neighbour discs, shear springs and (with rolling
    resistance; else 0) rolling springs."""
    n = s.disc_count[None]
    for i in range(n + 1):
        start[i] = s.neighbor_start[cur, i]
    for k in range(s.neighbor_start[cur, n]):
        disc[k] = nbr[cur, k]
        sh[k] = ti.cast(shear[cur, k], ti.f64)
        r = 0.0
        if ti.static(s.effects.rolling):
            r = shear[2 + cur, k]
        roll[k] = ti.cast(r, ti.f64)


@ti.kernel
def import_rows(s: ti.template(), nbr: ti.template(), shear: ti.template(), cur: ti.i32,
                start: I32, disc: I32, sh: F64, roll: F64, build: F64):
    """Load a list (rows, shear and rolling history, build positions) into buffer ``cur``."""
    n = s.disc_count[None]
    for i in range(n + 1):
        s.neighbor_start[cur, i] = start[i]
    for k in range(start[n]):
        nbr[cur, k] = disc[k]
        shear[cur, k] = ti.cast(sh[k], float)
        if ti.static(s.effects.rolling):
            shear[2 + cur, k] = ti.cast(roll[k], float)
    for i in range(n):
        s.disc_build_position[i] = ti.Vector([ti.cast(build[2 * i], float), ti.cast(build[2 * i + 1], float)])
    s.neighbor_total[None] = start[n]


@ti.kernel
def export_build(s: ti.template(), build: F64):
    for i in range(s.disc_count[None]):
        for c in ti.static(range(2)):
            build[2 * i + c] = ti.cast(s.disc_build_position[i][c], ti.f64)


def grow_list(slot, cur: int, disc_count: int, rows: int) -> None:
    """Reallocate the slot's list buffers for ``rows`` rows, keeping buffer ``cur`` (its rows,
    shear history and build positions; the walls' near lists are fields of their own)."""
    start, disc, shear, roll = rows_to_numpy(slot, cur, disc_count, rolling=True, raw=True)
    build = np.empty(2 * disc_count, np.float64)
    export_build(slot, build)
    slot.alloc_list(rows)
    import_rows(slot, slot.neighbor_disc, slot.neighbor_shear, cur, start, disc, shear, roll, build)


def rows_to_numpy(slot, cur: int, disc_count: int, *, rolling: bool = False, raw: bool = False):
    """The list in buffer ``cur`` as numpy: row starts (disc_count + 1), then the neighbour disc
    and the shear spring force [N] of each row (``rolling``: and its rolling spring's moment
    [N m], 0 without rolling resistance). In a periodic cell the disc is the row's code (disc
    and image, ``decode_rows``) with ``raw``, else the disc alone."""
    start = np.empty(disc_count + 1, np.int32)
    disc = np.empty(slot.list_capacity, np.int32)
    shear = np.empty(slot.list_capacity, np.float64)
    roll = np.empty(slot.list_capacity, np.float64)
    export_rows(slot, slot.neighbor_disc, slot.neighbor_shear, cur, start, disc, shear, roll)
    total = int(start[-1])
    disc = disc[:total]
    if slot.effects.periodic and not raw:
        disc = decode_rows(disc)[0]
    if rolling:
        return start, disc, shear[:total], roll[:total]
    return start, disc, shear[:total]


def decode_rows(code: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(disc, kx, ky) of a periodic cell's row codes (``cell.encode``)."""
    code = np.asarray(code, np.int64) & 0xFFFFFFFF
    img = code >> cell.DISC_BITS
    return (code & cell.DISC_MASK).astype(np.int32), img // 8 - 16, img % 8 - 4


def encode_rows(disc, kx, ky) -> np.ndarray:
    """Row codes of discs and images (the inverse of ``decode_rows``), as int32."""
    code = np.asarray(disc, np.int64) | (((np.asarray(ky, np.int64) + 4) + 8 * (np.asarray(kx, np.int64) + 16))
                                         << cell.DISC_BITS)
    return code.astype(np.uint32).view(np.int32)
