"""Synthetic snapshots for the rendering tests: random polygons or discs with random chains.

Not a packing and no physics: polygons with docs/physics.md's vertex angles on a jittered grid,
discs scattered inside them, and exponentially distributed forces between grid neighbours.
A plain helper module, not a fixture of conftest.py: the rendering tests import it by name
(pytest puts tests/ on sys.path).
"""
import math

import numpy as np

from taichidem.show.snapshot import Snapshot

__all__ = ["synthetic_snapshot"]


def synthetic_snapshot(body_count: int, edges: int, seed: int = 0, box=(0.3, 0.6), *,
                       discs_per_body: int = 34, contacts_per_body: float = 2.5,
                       mean_force: float = 2.0e3) -> Snapshot:
    """Random polygons (docs/physics.md vertex angles) on a jittered grid in a box of size ``box``
    = (width, height) [m], ``discs_per_body`` discs scattered inside each polygon, and about
    ``contacts_per_body`` x body_count contacts between grid neighbours with exponentially
    distributed forces of mean ``mean_force`` [N]. edges = 0 gives disc bodies."""
    rng = np.random.default_rng(seed)
    width, height = float(box[0]), float(box[1])
    cols = max(1, round(math.sqrt(body_count * width / height)))
    rows = math.ceil(body_count / cols)
    dx, dy = width / cols, height / rows
    slot = np.arange(body_count)
    grid = np.stack([slot % cols, slot // cols], axis=1)
    centre = (grid + 0.5) * [dx, dy] + rng.uniform(-0.04, 0.04, (body_count, 2)) * [dx, dy]
    radius = 0.5 * min(dx, dy) * rng.uniform(0.85, 1.08, body_count)

    outlines, disc_pos, disc_rad, disc_body = [], [], [], []
    for b in range(body_count):
        if edges == 0:
            outlines.append(None)
            disc_pos.append(centre[b][None])
            disc_rad.append([radius[b]])
            disc_body.append([b])
            continue
        delta = rng.uniform()
        theta = 2 * np.pi * (1 + (2 * rng.uniform(size=edges) - 1) * delta) / edges
        theta *= 2 * np.pi / theta.sum()
        angle = 0.5 * np.pi * rng.uniform() + np.cumsum(theta)
        poly = centre[b] + radius[b] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        outlines.append(poly)
        # Discs at random points of the fan triangles, weighted by area (a stand-in for the
        # clump mesh: right count and sizes, not the right layout).
        a, c = poly - centre[b], np.roll(poly, -1, axis=0) - centre[b]
        tri_area = 0.5 * np.abs(a[:, 0] * c[:, 1] - a[:, 1] * c[:, 0])
        tri = rng.choice(edges, size=discs_per_body, p=tri_area / tri_area.sum())
        u, v = rng.uniform(size=(2, discs_per_body))
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        disc_pos.append(centre[b] + 0.85 * (u[:, None] * a[tri] + v[:, None] * c[tri]))
        disc_rad.append(np.full(discs_per_body, math.sqrt(tri_area.sum() / discs_per_body / np.pi)))
        disc_body.append(np.full(discs_per_body, b))

    index = {tuple(g): b for b, g in enumerate(grid)}
    pairs = [(b, index[(g[0] + sx, g[1] + sy)]) for b, g in enumerate(grid)
             for sx, sy in ((1, 0), (0, 1), (1, 1), (-1, 1))
             if (g[0] + sx, g[1] + sy) in index]
    pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    keep = rng.permutation(len(pairs))[:min(len(pairs), round(contacts_per_body * body_count))]
    pairs = pairs[np.sort(keep)]
    force = rng.exponential(mean_force, len(pairs))
    return Snapshot(
        disc_position=np.concatenate(disc_pos), disc_radius=np.concatenate(disc_rad),
        disc_body=np.concatenate(disc_body).astype(np.int64), body_position=centre,
        body_edges=np.full(body_count, edges, dtype=np.int64), body_outline=tuple(outlines),
        walls=(0.0, width, 0.0, height), contact_body=pairs, contact_force=force,
        caption=f"synthetic (n={edges}, {body_count} bodies)  seed {seed}",
        body_value=centre[:, 1] / height)
