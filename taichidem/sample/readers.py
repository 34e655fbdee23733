"""Particle files of other codes read into a scene: CSV tables, LAMMPS data files and LAMMPS dumps.

Owns: ``Particles`` (one row per disc: id, position [m], radius [m], and where the file has
them mass [kg per m], velocity [m/s], spin [rad/s], body (molecule) and type; the box the file
states), the three readers ``read_csv``, ``read_lammps_data`` and ``read_lammps_dump`` (each
refuses a file it cannot read with one ValueError naming the file, the line or column and what
is allowed), and ``builder_from`` (a ``WorldBuilder`` with one body per disc, or one rigid body
per molecule). ``read_particles`` picks the reader from the file's name and content.

Masses: a file's mass column is taken as the disc's mass per metre of thickness, what taichidem
and a LAMMPS export of it (``taichidem.record.lammps``) mean by mass; a LAMMPS data file holds a
density column, of which LAMMPS's read_data makes 4/3 pi r^3 x density, and that is read here
too. Without a mass the disc gets its material's density x pi r^2. A rigid body made of a
molecule's discs has their summed mass and their mass-weighted centre as its centroid, as
LAMMPS's ``fix rigid`` computes them from its atoms (the overlaps of a clump's discs count twice;
a taichidem clump carries its polygon's mass), and the sum of m (r^2 / 2 + |x - c|^2) as its
inertia, each disc's own m r^2 / 2 (fix rigid counts a sphere's, 2/5 m r^2).

The readers are written here (the csv module and numpy parse the lines): no maintained library
reads LAMMPS data files and dumps into numpy without also installing LAMMPS itself.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from taichidem.sample.builder import WorldBuilder
from taichidem.scene import Material, box_walls

#: the column names ``read_csv`` and ``read_lammps_dump`` know, and the quantity each gives
COLUMNS = {"id": "id", "x": "x", "y": "y", "radius": "radius", "r": "radius", "diameter": "diameter",
           "d": "diameter", "mass": "mass", "vx": "vx", "vy": "vy", "spin": "spin", "omegaz": "spin",
           "body": "body", "mol": "body", "molecule": "body", "type": "type", "xu": "x", "yu": "y",
           "xs": "xs", "ys": "ys"}


@dataclass
class Particles:
    """Discs read from a file, one row each, in the file's id order."""
    id: np.ndarray                       # (N,) int
    position: np.ndarray                 # (N, 2) [m]
    radius: np.ndarray                   # (N,) [m]
    mass: np.ndarray | None = None       # (N,) [kg per m of thickness]
    velocity: np.ndarray | None = None   # (N, 2) [m/s]
    spin: np.ndarray | None = None       # (N,) [rad/s]
    body: np.ndarray | None = None       # (N,) int: discs of one body (a LAMMPS molecule)
    type: np.ndarray | None = None       # (N,) int: the file's atom type (1-based in LAMMPS)
    box: tuple[float, float, float, float] | None = None   # x_lo, x_hi, y_lo, y_hi [m]
    source: str = field(default="", repr=False)

    def __post_init__(self):
        n = len(self.id)
        where = self.source or "particles"
        if n == 0:
            raise ValueError(f"{where}: no particles in the file")
        for name in ("position", "radius", "mass", "velocity", "spin"):
            value = getattr(self, name)
            if value is not None and not np.all(np.isfinite(value)):
                k = int(np.flatnonzero((~np.isfinite(np.reshape(value, (n, -1)))).any(axis=1))[0])
                raise ValueError(f"{where}: {name} of particle {int(self.id[k])} is not finite; every "
                                 "value must be a finite number")
        bad = np.flatnonzero(self.radius <= 0)
        if bad.size:
            raise ValueError(f"{where}: particle {int(self.id[bad[0]])} has radius "
                             f"{float(self.radius[bad[0]])!r}; radii must be > 0 [m]")
        if self.mass is not None and np.any(self.mass <= 0):
            k = int(np.flatnonzero(self.mass <= 0)[0])
            raise ValueError(f"{where}: particle {int(self.id[k])} has mass {float(self.mass[k])!r}; "
                             "masses must be > 0 [kg per m]")
        if len(np.unique(self.id)) != n:
            raise ValueError(f"{where}: particle ids repeat; each row needs its own id")

    @property
    def count(self) -> int:
        return len(self.id)


def _numbers(rows, names, where, *, trailing=0):
    """The rows (lists of strings) as a float array, or ValueError naming the line and column;
    ``trailing``: values a row may carry after the named ones (a data file's image flags)."""
    out = np.empty((len(rows), len(names)))
    for i, (line_no, row) in enumerate(rows):
        if len(row) not in (len(names), len(names) + trailing):
            more = f" (or {len(names) + trailing})" if trailing else ""
            raise ValueError(f"{where}, line {line_no}: {len(row)} values, {len(names)}{more} expected "
                             f"({' '.join(names)})")
        for j, name in enumerate(names):
            try:
                out[i, j] = float(row[j])
            except ValueError:
                raise ValueError(f"{where}, line {line_no}: {name}={row[j]!r} is not a number") from None
    return out


def _table(columns: dict, where: str, box=None) -> Particles:
    """Particles from named float columns (names already mapped through ``COLUMNS``)."""
    n = len(next(iter(columns.values())))
    for need in ("x", "y"):
        if need not in columns:
            raise ValueError(f"{where}: no {need} column; the columns allowed are "
                             f"{', '.join(sorted(COLUMNS))}")
    if "radius" in columns:
        radius = columns["radius"]
    elif "diameter" in columns:
        radius = 0.5 * columns["diameter"]
    else:
        raise ValueError(f"{where}: no radius (or diameter) column; the columns allowed are "
                         f"{', '.join(sorted(COLUMNS))}")
    def integers(name, value):
        if value is None:
            return None
        if not (np.all(np.isfinite(value)) and np.all(value == np.round(value))
                and np.all(np.abs(value) < 2.0 ** 53)):
            raise ValueError(f"{where}: the {name} column must hold integers (finite, below 2^53)")
        return value.astype(np.int64)
    ids = integers("id", columns.get("id", np.arange(1, n + 1, dtype=np.float64)))
    order = np.argsort(ids, kind="stable")

    def pick(a):
        return None if a is None else a[order]
    has_v = "vx" in columns or "vy" in columns
    velocity = np.column_stack([columns.get("vx", np.zeros(n)), columns.get("vy", np.zeros(n))]) if has_v else None
    return Particles(id=ids[order], position=np.column_stack([columns["x"], columns["y"]])[order],
                     radius=radius[order], mass=pick(columns.get("mass")), velocity=pick(velocity),
                     spin=pick(columns.get("spin")), body=pick(integers("body", columns.get("body"))),
                     type=pick(integers("type", columns.get("type"))),
                     box=box, source=where)


def read_csv(path) -> Particles:
    """A CSV table with a header row naming its columns (``COLUMNS``: x, y and radius or
    diameter [m] at least; id, mass, vx, vy, spin, body, type where known), comma or whitespace
    separated; lines starting with # are skipped."""
    where = str(path)
    lines = [(k + 1, line) for k, line in enumerate(Path(path).read_text().splitlines())
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"{where}: empty; a header row (x, y, radius, ...) and one row per particle expected")
    delimiter = "," if "," in lines[0][1] else None

    def split(text):
        return next(csv.reader([text])) if delimiter else text.split()
    header = [h.strip().lower() for h in split(lines[0][1])]
    unknown = [h for h in header if h not in COLUMNS]
    if unknown:
        raise ValueError(f"{where}, line {lines[0][0]}: unknown column(s) {', '.join(unknown)}; the "
                         f"columns allowed are {', '.join(sorted(COLUMNS))}")
    names = [COLUMNS[h] for h in header]
    if len(set(names)) != len(names):
        raise ValueError(f"{where}: a quantity is named twice in the header {header}")
    values = _numbers([(k, [c.strip() for c in split(s)]) for k, s in lines[1:]], header, where)
    if not len(values):
        raise ValueError(f"{where}: a header and no particle rows")
    return _table({name: values[:, j] for j, name in enumerate(names)}, where)


#: the LAMMPS atom styles ``read_lammps_data`` reads: the Atoms columns after id and type
DATA_STYLES = {"sphere": ("diameter", "density", "x", "y", "z"),
               "hybrid sphere molecular": ("x", "y", "z", "diameter", "density", "molecule"),
               "hybrid molecular sphere": ("x", "y", "z", "molecule", "diameter", "density")}


def read_lammps_data(path, *, style: str | None = None) -> Particles:
    """A LAMMPS data file of spheres: positions, radii, masses (4/3 pi r^3 x density, as
    read_data makes them), the Velocities section if there is one (vx, vy, omega z), the
    molecule as the body, the box from xlo xhi and ylo yhi. style: the atom style, one of
    ``DATA_STYLES`` (default: the comment after ``Atoms``, as write_data writes it; a hybrid
    style's comment is only "hybrid", so give its sub-styles in order, except in a file of
    taichidem's export, which is "hybrid sphere molecular")."""
    where = str(path)
    text = Path(path).read_text().splitlines()
    if not text:
        raise ValueError(f"{where}: empty; a LAMMPS data file expected")
    box = [math.nan] * 4
    given, section, style, atoms, velocities = style, None, None, [], []
    for k, raw in enumerate(text[1:], start=2):   # line 1 is the title
        line = raw.split("#")[0].strip()
        comment = raw.split("#", 1)[1].strip() if "#" in raw else ""
        if not line:
            continue
        head = line.split()
        if head[0] in ("Atoms", "Velocities", "Masses", "Bonds", "Pair", "PairIJ", "Angles"):
            section = head[0]
            if section == "Atoms":
                style = " ".join(comment.split())
            continue
        if section is None:
            for key, at in (("xlo xhi", 0), ("ylo yhi", 2)):
                if line.endswith(key):
                    try:
                        box[at:at + 2] = float(head[0]), float(head[1])
                    except (ValueError, IndexError):
                        raise ValueError(f"{where}, line {k}: {line!r}: two numbers expected before "
                                         f"{key!r}") from None
        elif section == "Atoms":
            atoms.append((k, head))
        elif section == "Velocities":
            velocities.append((k, head))
    if given is not None:
        style = " ".join(str(given).split())
    elif style == "hybrid" and text[0].startswith("LAMMPS data file by taichidem"):
        style = "hybrid sphere molecular"
    if style not in DATA_STYLES:
        raise ValueError(f"{where}: atom style {style or '(none named after Atoms)'!r} is not read; give "
                         "style= one of the styles read: "
                         f"{', '.join(repr(s) for s in DATA_STYLES)} (a hybrid style's sub-styles in "
                         "the order of its atom_style command)")
    if not atoms:
        raise ValueError(f"{where}: no Atoms section")
    cols = ("id", "type") + DATA_STYLES[style]
    a = _numbers(atoms, cols, where, trailing=3)   # three image flags may follow
    c = {name: a[:, j] for j, name in enumerate(cols)}
    columns = dict(id=c["id"], type=c["type"], x=c["x"], y=c["y"], diameter=c["diameter"],
                   mass=4.0 / 3.0 * math.pi * (0.5 * c["diameter"]) ** 3 * c["density"])
    if "molecule" in c:
        columns["body"] = c["molecule"]
    if velocities:
        v = _numbers(velocities, ("id", "vx", "vy", "vz", "wx", "wy", "wz"), where)
        if not (np.all(np.isfinite(v[:, 0])) and np.all(np.abs(v[:, 0]) < 2.0 ** 53)):
            raise ValueError(f"{where}: Velocities ids must be integers (finite, below 2^53)")
        if not (np.all(np.isfinite(c["id"])) and np.all(np.abs(c["id"]) < 2.0 ** 53)):
            raise ValueError(f"{where}: Atoms ids must be integers (finite, below 2^53)")
        by_id = {int(i): row for i, row in zip(v[:, 0], v)}
        missing = [int(i) for i in c["id"] if int(i) not in by_id]
        if missing:
            raise ValueError(f"{where}: no Velocities row for atom {missing[0]}")
        rows = np.array([by_id[int(i)] for i in c["id"]])
        columns.update(vx=rows[:, 1], vy=rows[:, 2], spin=rows[:, 6])
    if any(math.isnan(b) for b in box):
        raise ValueError(f"{where}: no 'xlo xhi' and 'ylo yhi' lines before the sections")
    return _table(columns, where, box=(box[0], box[1], box[2], box[3]))


def read_lammps_dump(path, *, frame: int = -1) -> Particles:
    """One frame of a LAMMPS text dump (``dump custom``; default the last): the columns of its
    ``ITEM: ATOMS`` line that ``COLUMNS`` knows (id, x or xu or xs, y, radius or diameter at
    least; mol, type, mass, vx, vy, omegaz where dumped; other columns are left out), the box
    from ``ITEM: BOX BOUNDS`` (scaled xs, ys unscaled by it)."""
    where = str(path)
    lines = Path(path).read_text().splitlines()
    starts = [k for k, line in enumerate(lines) if line.startswith("ITEM: TIMESTEP")]
    if not starts:
        raise ValueError(f"{where}: no 'ITEM: TIMESTEP' line: not a LAMMPS text dump")
    if not -len(starts) <= frame < len(starts):
        raise ValueError(f"frame={frame}: the dump has {len(starts)} frame(s); allowed "
                         f"[{-len(starts)}, {len(starts) - 1}]")
    k0 = starts[frame]
    k1 = starts[frame + 1] if frame != -1 and frame + 1 < len(starts) else len(lines)
    block = lines[k0:k1]
    try:
        kb = next(i for i, s in enumerate(block) if s.startswith("ITEM: BOX BOUNDS"))
        ka = next(i for i, s in enumerate(block) if s.startswith("ITEM: ATOMS"))
        bx, by = block[kb + 1].split(), block[kb + 2].split()
        box = (float(bx[0]), float(bx[1]), float(by[0]), float(by[1]))
    except (StopIteration, IndexError, ValueError):
        raise ValueError(f"{where}: frame {frame} has no readable 'ITEM: BOX BOUNDS' and 'ITEM: ATOMS' "
                         "lines") from None
    header = block[ka].split()[2:]
    keep = [(j, COLUMNS[h.lower()]) for j, h in enumerate(header) if h.lower() in COLUMNS]
    rows = []
    for i, line in enumerate(block[ka + 1:]):
        if line.strip():
            row = line.split()
            if len(row) != len(header):
                raise ValueError(f"{where}, line {k0 + ka + 2 + i}: {len(row)} values, {len(header)} "
                                 f"columns named ({' '.join(header)})")
            rows.append((k0 + ka + 2 + i, [row[j] for j, _ in keep]))
    values = _numbers(rows, [header[j] for j, _ in keep], where)
    columns = {name: values[:, n] for n, (_, name) in enumerate(keep)}
    if "xs" in columns and "x" not in columns:
        columns["x"] = box[0] + columns.pop("xs") * (box[1] - box[0])
    if "ys" in columns and "y" not in columns:
        columns["y"] = box[2] + columns.pop("ys") * (box[3] - box[2])
    columns.pop("xs", None)
    columns.pop("ys", None)
    if not rows:
        raise ValueError(f"{where}: frame {frame} has no atoms")
    return _table(columns, where, box=box)


def read_particles(path, *, frame: int = -1, style: str | None = None) -> Particles:
    """The particles of ``path``: a LAMMPS dump (its first line is ``ITEM: TIMESTEP``; ``frame``
    of it), a LAMMPS data file (``.data``, ``.lmp``, or an 'N atoms' header line; its ``style``)
    or else a CSV table."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{path}: no such file")
    head = p.read_text().splitlines()[:12]
    if head and head[0].startswith("ITEM: TIMESTEP"):
        return read_lammps_dump(p, frame=frame)
    if p.suffix in (".data", ".lmp") or any(s.strip().endswith(" atoms") for s in head[1:]):
        return read_lammps_data(p, style=style)
    return read_csv(p)


def builder_from(particles: Particles, *, materials=(Material(),), walls=None, rigid: bool = False,
                 kinematic=None) -> WorldBuilder:
    """A ``WorldBuilder`` of ``particles``: one disc body each (``rigid=False``), or one rigid body
    per ``body`` (molecule) id (``rigid=True``; discs without one, or with molecule 0 or below,
    LAMMPS's free atoms, stay single). Material: the
    file's type - 1 (LAMMPS types are 1-based) when there is more than one material, else 0.
    Walls: given, or a box at the file's box (a LAMMPS box, which an export pads: give the
    scene's walls to have them back), or (a CSV) one enclosing every disc with the largest radius
    to spare on each side.
    kinematic: body ids (the file's) to hold."""
    p = particles
    if walls is None:
        pad = float(p.radius.max())
        x0, x1, y0, y1 = p.box if p.box is not None else (
            float(np.min(p.position[:, 0] - p.radius)) - pad, float(np.max(p.position[:, 0] + p.radius)) + pad,
            float(np.min(p.position[:, 1] - p.radius)) - pad, float(np.max(p.position[:, 1] + p.radius)) + pad)
        walls = box_walls(x1 - x0, y1 - y0, x0=x0, y0=y0)
    b = WorldBuilder(materials=materials, walls=walls)
    mats = tuple(materials)
    material = np.zeros(p.count, np.int64)
    if len(mats) > 1 and p.type is not None:
        material = p.type - 1
        bad = np.flatnonzero((material < 0) | (material >= len(mats)))
        if bad.size:
            raise ValueError(f"{p.source}: particle {int(p.id[bad[0]])} has type {int(p.type[bad[0]])}; "
                             f"with {len(mats)} materials the types allowed are 1..{len(mats)}")
    held = set(int(k) for k in (kinematic or ()))
    velocity = p.velocity if p.velocity is not None else np.zeros((p.count, 2))
    spin = p.spin if p.spin is not None else np.zeros(p.count)
    rho = np.array([m.density for m in mats])[material]
    mass = p.mass if p.mass is not None else rho * math.pi * p.radius ** 2
    groups: list[np.ndarray]
    if rigid and p.body is not None:
        # molecule 0 (or below) marks a free atom in LAMMPS: each such disc is a body of its own
        key = np.where(p.body > 0, p.body, -1 - np.arange(p.count))
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        groups = [np.flatnonzero(inverse == g) for g in np.argsort(first, kind="stable")]
    else:
        groups = [np.array([k]) for k in range(p.count)]
    for g in groups:
        body_of = p.body if rigid and p.body is not None else None
        ident = int(body_of[g[0]]) if body_of is not None and body_of[g[0]] > 0 else int(p.id[g[0]])
        m = mass[g]
        total = float(m.sum())
        c = (m[:, None] * p.position[g]).sum(axis=0) / total
        arm = p.position[g] - c
        inertia = float(np.sum(m * (0.5 * p.radius[g] ** 2 + np.sum(arm ** 2, axis=1))))
        if len(np.unique(material[g])) > 1:
            raise ValueError(f"{p.source}: body {ident} has discs of different types; one body, one material")
        v = (m[:, None] * velocity[g]).sum(axis=0) / total
        b.add_body(disc_offset=arm if len(g) > 1 else np.zeros((1, 2)), disc_radius=p.radius[g], mass=total,
                   inertia=inertia, position=tuple(c) if len(g) > 1 else tuple(p.position[g[0]]),
                   velocity=tuple(v), spin=float(spin[g].mean()), material=int(material[g[0]]),
                   kinematic=ident in held)
    return b
