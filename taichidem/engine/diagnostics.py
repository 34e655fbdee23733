"""What a simulation's state means, computed in numpy off the hot path.

Owns: the disc-disc contacts now (each pair once), the disc-wall contacts now (every wall), the
energies, PFC's
unbalanced-force ratio, and the critical time step (min over bodies of sqrt(m/K_t) and
sqrt(I/K_r) from their current contacts). Each reads one state download and one list export.
"""
from __future__ import annotations

import numpy as np

from taichidem.engine import neighbors, walls
from taichidem.engine.fields import SEGMENT_SLOTS
from taichidem.engine.results import Contacts, Energy, WallContacts


def contacts(sim, state=None) -> Contacts:
    """Disc-disc contacts now, each pair once (i < j): disc indices, bodies, normal n (i->j),
    overlap [m], elastic normal force [N], shear spring force [N], kn, ks [N/m], contact point
    [m]. ``state``: ``World.state()`` of now, if already read. In a periodic cell n and the
    point are those of disc j's image nearest disc i (``taichidem.engine.cell``)."""
    w = sim.world
    start, nbr, shear, roll = neighbors.rows_to_numpy(w.slot, sim.state.current, w.disc_count, rolling=True,
                                                      raw=True)
    shift = None
    if w.effects.periodic:
        nbr, kx, ky = neighbors.decode_rows(nbr)
        f = w.cell_values()
        shift = np.column_stack([kx * f[2] + ky * f[4], ky * f[3]])
    i = np.repeat(np.arange(w.disc_count, dtype=np.int64), np.diff(start))
    lay = w.layout   # the rows are the fields' (``order.Layout``): so are the arrays read here
    pos = lay.discs_in((state or w.state())["disc_position"])
    rad = lay.discs_in(w.radius_np)
    keep = i < nbr
    i, j, shear, roll = i[keep], nbr[keep].astype(np.int64), shear[keep], roll[keep]
    d = pos[j] - pos[i]
    if shift is not None:
        d = d - shift[keep]
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    overlap = rad[i] + rad[j] - dist
    touch = overlap > 0
    i, j, d, dist, overlap, shear, roll = (a[touch] for a in (i, j, d, dist, overlap, shear, roll))
    n = d / dist[:, None]
    mat = lay.discs_in(w.desc.disc_material)
    kn = w.pair_table[mat[i], mat[j], 0]
    point = pos[i] + (rad[i] - 0.5 * overlap)[:, None] * n
    ks = w.pair_table[mat[i], mat[j], 1]
    if not lay.identity:   # the user's disc indices, each pair with i < j
        i, j = lay.disc_order[i], lay.disc_order[j]
        swap = i > j
        i, j = np.where(swap, j, i), np.where(swap, i, j)
        n = np.where(swap[:, None], -n, n)
        roll = np.where(swap, -roll, roll)
    body = w.desc.disc_body
    return Contacts(disc_i=i, disc_j=j, body_i=body[i].astype(np.int64), body_j=body[j].astype(np.int64),
                    normal=n, overlap=overlap, normal_force=kn * overlap,
                    shear_force=shear if w.effects.friction else 0 * shear,
                    kn=kn, ks=ks, point=point, rolling_moment=roll)


def wall_contacts(sim) -> WallContacts:
    """Disc-wall contacts now (at the discs' positions now, overlap > 0), every wall: disc, wall
    and segment index, overlap [m], normal from the wall to the disc, contact point [m] (in the
    middle of the overlap), the elastic force on the disc (kn x overlap along the normal and the
    shear spring along the tangent) [N], normal force kn x overlap [N], kn, ks [N/m], shear
    spring force [N]."""
    w = sim.world
    cap = SEGMENT_SLOTS * max(int(w.slot.wall_candidate_total[None]), 1)
    ints = np.empty(2 * cap, np.int32)
    f = np.empty(7 * cap, np.float64)
    k = walls.contacts_now(w.slot, w.slot.wall_slots, ints, f)
    ints = ints[:2 * k].reshape(k, 2).astype(np.int64)
    f = f[:7 * k].reshape(k, 7)
    disc, seg = ints[:, 0], ints[:, 1]
    if not w.layout.identity:   # the user's disc indices
        disc = w.layout.disc_order[disc]
    wall = w.segments["wall"][seg].astype(np.int64)
    table = w.wall_table[w.desc.disc_material[disc], wall]
    normal, fn, fs = f[:, 1:3], table[:, 0] * f[:, 0], f[:, 5]
    force = fn[:, None] * normal + fs[:, None] * np.column_stack([normal[:, 1], -normal[:, 0]])
    return WallContacts(disc=disc, wall=wall, segment=seg, overlap=f[:, 0], normal=normal, point=f[:, 3:5],
                        force=force, normal_force=fn, kn=table[:, 0], ks=table[:, 1], shear_force=fs,
                        rolling_moment=f[:, 6])


def energy(sim) -> Energy:
    """Kinetic (translation + rotation), elastic (normal + shear springs) and gravitational
    potential energy [J per m]."""
    w = sim.world
    m = w.desc.body_mass
    state = w.state()
    v = state["body_velocity"]
    om = state["body_spin"]
    kin_t = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", v, v)))
    kin_r = 0.5 * float(np.sum(w.desc.body_inertia * om ** 2))
    c = contacts(sim, state)
    wc = wall_contacts(sim)
    el = 0.5 * float(np.sum(c.kn * c.overlap ** 2)) + 0.5 * float(np.sum(wc.kn * wc.overlap ** 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        if w.effects.friction:
            el += 0.5 * float(np.sum(np.where(c.ks > 0, c.shear_force ** 2 / c.ks, 0.0)))
        if w.effects.wall_shear:
            el += 0.5 * float(np.sum(np.where(wc.ks > 0, wc.shear_force ** 2 / wc.ks, 0.0)))
        if w.effects.rolling:
            el += rolling_energy(sim, c, wc)
    g = np.asarray(w.desc.gravity, dtype=np.float64)
    height = state["body_position"][:, 0] * g[0] + state["body_position"][:, 1] * g[1]  # no BLAS
    potential = -float(np.sum(m * height)) if np.any(g != 0) else 0.0
    return Energy(kinetic=kin_t + kin_r, kinetic_translation=kin_t, kinetic_rotation=kin_r, elastic=el,
                  potential=potential, total=kin_t + kin_r + el + potential)


def rolling_stiffness(sim, c: Contacts, wc: WallContacts) -> tuple[np.ndarray, np.ndarray]:
    """k_r [N m/rad] of the disc-disc contacts ``c`` and the wall contacts ``wc`` (given, or
    k_s R_eff^2; ``contact.rolling_constants``)."""
    w = sim.world
    mat, r = w.desc.disc_material, w.radius_np
    pair, wall = w.roll_tables
    reff = r[c.disc_i] * r[c.disc_j] / (r[c.disc_i] + r[c.disc_j])
    kr = pair[mat[c.disc_i], mat[c.disc_j], 1]
    kw = wall[mat[wc.disc], wc.wall, 1]
    return np.where(kr > 0, kr, c.ks * reff ** 2), np.where(kw > 0, kw, wc.ks * r[wc.disc] ** 2)


def rolling_energy(sim, c: Contacts, wc: WallContacts) -> float:
    """The rolling springs' energy M^2 / (2 k_r) [J per m] of the contacts ``c`` and ``wc``."""
    kr, kw = rolling_stiffness(sim, c, wc)
    return 0.5 * float(np.sum(np.where(kr > 0, c.rolling_moment ** 2 / kr, 0.0))) \
        + 0.5 * float(np.sum(np.where(kw > 0, wc.rolling_moment ** 2 / kw, 0.0)))


def unbalanced_ratio(sim) -> float:
    """PFC's equilibrium ratio: mean |unbalanced body force| (contact forces, gravity and
    external forces) over the free bodies (kinematic ones are moved whatever their load) / mean
    contact normal force (disc, wall and segment contacts); with no contact 0 if no force acts,
    inf if one does (a body in free fall is not at rest)."""
    w = sim.world
    desc = w.desc
    now = w.state()
    fb = np.add.reduceat(now["disc_force"], desc.body_disc_start[:-1], axis=0)
    g = np.asarray(desc.gravity, dtype=np.float64)
    if np.any(g != 0):
        fb = fb + desc.body_mass[:, None] * g
    if w.effects.external:
        fb = fb + w.external_force
    if w.effects.kinematic:
        fb = fb[~np.asarray(desc.body_kinematic, bool)]
    allf = np.concatenate([contacts(sim, now).normal_force, wall_contacts(sim).normal_force])
    unbalanced = float(np.mean(np.linalg.norm(fb, axis=1))) if fb.shape[0] else 0.0
    if allf.size == 0 or not np.any(allf):
        # no contact: at rest only if nothing pulls on the bodies (a falling body is not)
        return 0.0 if unbalanced == 0.0 else float("inf")
    return unbalanced / float(np.mean(allf))


def critical_dt(sim) -> float:
    """Critical step [s]: min over bodies of sqrt(m/K_t) and sqrt(I/K_r) (docs/physics.md), K_t
    the summed stiffness max(kn, ks) of the body's current contacts (disc and wall), K_r the same
    times the squared lever arm to the centroid (of a wall contact: the distance from the centroid
    to the far side of the disc, an upper bound; with rolling resistance plus each contact's k_r).
    A body with no contact counts one contact of the stiffest pair its material can form, at its
    outermost disc."""
    w = sim.world
    desc = w.desc
    state = w.state()
    c = contacts(sim, state)
    wc = wall_contacts(sim)
    pos_b = state["body_position"]
    pos_d = state["disc_position"]
    B = w.body_count
    kt = np.zeros(B)
    kr = np.zeros(B)
    k = np.maximum(c.kn, c.ks)
    for bodies in (c.body_i, c.body_j):
        np.add.at(kt, bodies, k)
        lever = c.point - pos_b[bodies]
        np.add.at(kr, bodies, k * np.einsum("ij,ij->i", lever, lever))
    kw = np.maximum(wc.kn, wc.ks)
    bw = desc.disc_body[wc.disc]
    np.add.at(kt, bw, kw)
    lever = pos_d[wc.disc] - pos_b[bw]
    reach = np.linalg.norm(lever, axis=1) + desc.disc_radius[wc.disc]
    np.add.at(kr, bw, kw * reach ** 2)
    if w.effects.rolling:   # the rolling springs turn the bodies too
        kr_pair, kr_wall = rolling_stiffness(sim, c, wc)
        for bodies in (c.body_i, c.body_j):
            np.add.at(kr, bodies, kr_pair)
        np.add.at(kr, bw, kr_wall)
    pair, wall = w.pair_table, w.wall_table
    kmax_mat = np.maximum.reduce([pair.max(axis=(1, 2)), wall.max(axis=(1, 2))])
    mat_b = desc.disc_material[desc.body_disc_start[:-1]]
    reach_d = np.linalg.norm(desc.disc_offset, axis=1) + desc.disc_radius
    reach_b = np.maximum.reduceat(reach_d, desc.body_disc_start[:-1])
    lonely = kt == 0
    kt[lonely] = kmax_mat[mat_b[lonely]]
    kr[lonely] = kmax_mat[mat_b[lonely]] * reach_b[lonely] ** 2
    free = np.ones(B, bool) if not w.effects.kinematic else ~np.asarray(desc.body_kinematic, bool)
    if not np.any(free):  # every body is moved as prescribed: no step limit from the bodies
        free[:] = True
    dt = float(np.sqrt(desc.body_mass[free] / kt[free]).min())
    if w.effects.rotation:
        dt = min(dt, float(np.sqrt(desc.body_inertia[free] / kr[free]).min()))
    return dt


#: Largest rebound error accepted at the default step with damped contacts (0.5 %).
RESTITUTION_TOLERANCE = 0.005


def restitution_error(zeta: float, steps_per_contact: float) -> float:
    """Expected largest relative error of the restitution of a contact with damping ratio zeta
    resolved by ``steps_per_contact`` steps N, over where in a step the contact begins:
    (0.12 + 24 zeta^2) / N^2 (docs/physics.md, "Restitution"). The step's error is second order
    (``contact.damped_normal``); 24 zeta^2 was fitted on a model of the step for e = 0.05-0.95
    (N = 8-60), 0.12 is the part that does not vanish with the damping (the spring's own phase
    error, measured on the engine: 0.54 % at e = 0.9 and N = 4.45, 0.058 % at N = 8;
    docs/accuracy.md, the damped collision)."""
    return (0.12 + 24.0 * zeta * zeta) / (steps_per_contact * steps_per_contact)


def steps_per_damped_contact(zeta: float, tolerance: float = RESTITUTION_TOLERANCE) -> float:
    """Steps per contact that keep ``restitution_error`` at ``tolerance``: sqrt((0.12 + 24
    zeta^2) / tolerance) (5.4 / 15.7 / 41.3 at e = 0.9 / 0.5 / 0.1 for 0.5 %)."""
    return float(np.sqrt((0.12 + 24.0 * zeta * zeta) / tolerance))


def damped_contact_step(world) -> tuple[float, float, float]:
    """The step that resolves the shortest damped contact of the scene by
    ``steps_per_damped_contact(zeta)`` steps: returns (dt [s], zeta, contact duration t_c [s]) of
    the limiting contact, t_c =
    pi sqrt(m_eff / kn) / sqrt(1 - zeta^2) for the lightest bodies of each material pair (and a
    disc on a wall, m_eff = m); (inf, 0, inf) without damped contacts."""
    desc = world.desc
    mat_b = desc.disc_material[desc.body_disc_start[:-1]]
    free = np.ones(world.body_count, bool)
    if world.effects.kinematic:
        free = ~np.asarray(desc.body_kinematic, bool)
    best = (np.inf, 0.0, np.inf)
    light = {}
    for a in range(len(desc.materials)):
        sel = free & (mat_b == a)
        if np.any(sel):
            light[a] = float(desc.body_mass[sel].min())

    def consider(kn, zeta, meff):
        nonlocal best
        if zeta <= 0 or kn <= 0:
            return
        tc = np.pi * np.sqrt(meff / kn) / np.sqrt(1.0 - zeta * zeta)
        dt = tc / steps_per_damped_contact(zeta)
        if dt < best[0]:
            best = (float(dt), float(zeta), float(tc))
    for a, ma in light.items():
        for b, mb in light.items():
            consider(world.pair_table[a, b, 0], world.pair_table[a, b, 3], ma * mb / (ma + mb))
        for w in range(world.wall_count):
            consider(world.wall_table[a, w, 0], world.wall_table[a, w, 3], ma)
    return best
