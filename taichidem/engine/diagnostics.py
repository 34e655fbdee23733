"""What a stepper's state means, computed in numpy off the hot path.

Owns: the disc-disc contacts now (each pair once), the disc-wall contacts, the energies, PFC's
unbalanced-force ratio, and the critical time step (min over bodies of sqrt(m/K_t) and
sqrt(I/K_r) from their current contacts). Each reads one state download and one list export.
"""
from __future__ import annotations

import numpy as np

from taichidem.engine.results import Contacts, Energy, WallContacts


def contacts(stepper, state=None) -> Contacts:
    """Disc-disc contacts now, each pair once (i < j): disc indices, bodies, normal n (i->j),
    overlap [m], elastic normal force [N], shear spring force [N], kn, ks [N/m], contact point
    [m]. ``state``: ``World.state()`` of now, if already read."""
    w = stepper.world
    start, nbr, shear = stepper.neighbor_rows()
    i = np.repeat(np.arange(w.disc_count, dtype=np.int64), np.diff(start))
    pos = (state or w.state())["disc_position"]
    rad = w.radius_np
    keep = i < nbr
    i, j, shear = i[keep], nbr[keep].astype(np.int64), shear[keep]
    d = pos[j] - pos[i]
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    overlap = rad[i] + rad[j] - dist
    touch = overlap > 0
    i, j, d, dist, overlap, shear = i[touch], j[touch], d[touch], dist[touch], overlap[touch], shear[touch]
    n = d / dist[:, None]
    mat = w.desc.disc_material
    kn = w.pair_table[mat[i], mat[j], 0]
    body = w.desc.disc_body
    point = pos[i] + (rad[i] - 0.5 * overlap)[:, None] * n
    return Contacts(disc_i=i, disc_j=j, body_i=body[i].astype(np.int64), body_j=body[j].astype(np.int64),
                    normal=n, overlap=overlap, normal_force=kn * overlap,
                    shear_force=shear if w.effects.friction else 0 * shear,
                    kn=kn, ks=w.pair_table[mat[i], mat[j], 1], point=point)


def wall_contacts(stepper, state=None, wall_shear=None) -> WallContacts:
    """Disc-wall contacts now: disc index, wall index, overlap [m], normal force [N], kn, ks
    [N/m], shear spring force [N]."""
    w = stepper.world
    state = state or w.state()
    pos = state["disc_position"]
    rad = w.radius_np
    wp = state["wall_position"]
    gaps = np.stack([pos[:, 0] - wp[0], wp[1] - pos[:, 0], pos[:, 1] - wp[2], wp[3] - pos[:, 1]], axis=1)
    ov = rad[:, None] - gaps
    disc, wall = np.nonzero(ov > 0)
    wt = w.wall_table
    kn = wt[w.desc.disc_material[disc], wall, 0]
    if w.effects.wall_shear:
        if wall_shear is None:
            wall_shear = stepper.state.state_dict()["disc_wall_shear"]
        shear = wall_shear[disc, wall]
    else:
        shear = np.zeros(disc.size)
    return WallContacts(disc=disc.astype(np.int64), wall=wall.astype(np.int64), overlap=ov[disc, wall],
                        normal_force=kn * ov[disc, wall], kn=kn,
                        ks=wt[w.desc.disc_material[disc], wall, 1], shear_force=shear)


def energy(stepper) -> Energy:
    """Kinetic (translation + rotation), elastic (normal + shear springs) and gravitational
    potential energy [J per m]."""
    w = stepper.world
    m = w.desc.body_mass
    state = w.state()
    v = state["body_velocity"]
    om = state["body_spin"]
    kin_t = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", v, v)))
    kin_r = 0.5 * float(np.sum(w.desc.body_inertia * om ** 2))
    c = contacts(stepper, state)
    wc = wall_contacts(stepper, state)
    el = 0.5 * float(np.sum(c.kn * c.overlap ** 2)) + 0.5 * float(np.sum(wc.kn * wc.overlap ** 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        if w.effects.friction:
            el += 0.5 * float(np.sum(np.where(c.ks > 0, c.shear_force ** 2 / c.ks, 0.0)))
        if w.effects.wall_shear:
            el += 0.5 * float(np.sum(np.where(wc.ks > 0, wc.shear_force ** 2 / wc.ks, 0.0)))
    g = np.asarray(w.desc.gravity, dtype=np.float64)
    potential = -float(np.sum(m * (state["body_position"] @ g))) if np.any(g != 0) else 0.0
    return Energy(kinetic=kin_t + kin_r, kinetic_translation=kin_t, kinetic_rotation=kin_r, elastic=el,
                  potential=potential, total=kin_t + kin_r + el + potential)


def unbalanced_ratio(stepper) -> float:
    """PFC's equilibrium ratio: mean |unbalanced body force| (contact forces plus gravity) / mean
    contact normal force (disc and wall contacts); 0 with no contact."""
    w = stepper.world
    now = w.state()
    fb = np.add.reduceat(now["disc_force"], w.desc.body_disc_start[:-1], axis=0)
    g = np.asarray(w.desc.gravity, dtype=np.float64)
    if np.any(g != 0):
        fb = fb + w.desc.body_mass[:, None] * g
    allf = np.concatenate([contacts(stepper, now).normal_force,
                           wall_contacts(stepper, now).normal_force])
    if allf.size == 0:
        return 0.0
    return float(np.mean(np.linalg.norm(fb, axis=1)) / np.mean(allf))


def critical_dt(stepper) -> float:
    """Critical step [s]: min over bodies of sqrt(m/K_t) and sqrt(I/K_r) (docs/physics.md), K_t
    the summed stiffness max(kn, ks) of the body's current contacts (disc and wall), K_r the same
    times the squared lever arm to the centroid. A body with no contact counts one contact of
    the stiffest pair its material can form, at its outermost disc."""
    w = stepper.world
    desc = w.desc
    state = w.state()
    c = contacts(stepper, state)
    wc = wall_contacts(stepper, state, wall_shear=np.zeros((w.disc_count, 4)))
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
    pair, wall = w.pair_table, w.wall_table
    kmax_mat = np.maximum(pair.max(axis=(1, 2)), wall.max(axis=(1, 2)))
    mat_b = desc.disc_material[desc.body_disc_start[:-1]]
    reach_d = np.linalg.norm(desc.disc_offset, axis=1) + desc.disc_radius
    reach_b = np.maximum.reduceat(reach_d, desc.body_disc_start[:-1])
    lonely = kt == 0
    kt[lonely] = kmax_mat[mat_b[lonely]]
    kr[lonely] = kmax_mat[mat_b[lonely]] * reach_b[lonely] ** 2
    dt = float(np.sqrt(desc.body_mass / kt).min())
    if w.effects.rotation:
        dt = min(dt, float(np.sqrt(desc.body_inertia / kr).min()))
    return dt
