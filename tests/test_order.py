"""Memory order (``taichidem.engine.order``): the fields keep the bodies re-sorted along the
contact grid while every index the simulation takes or reports stays the user's.

Known answers: a run that re-sorts at every rebuild and one that never does take the same
steps up to rounding (over 500 steps of a shaken packing: positions within 1e-12 m, the same
contact pairs, shear springs within 1e-9 of the largest), because a re-sort carries every
spring; a checkpoint continues bit for bit through re-sorts; ``remove``, ``insert`` and
``set_body_motion`` act on the user's bodies.
"""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import taichidem as td
from taichidem.engine import Simulation
from taichidem.engine.order import Layout, cell_order, orient_rows
from taichidem.sample.builder import WorldBuilder
from taichidem.scene.materials import Material
from taichidem.scene.walls import box_walls

MAT = Material(density=2600.0, kn=1e6, ks=1e6, friction=0.4)
R = 0.002


def _heap(seed: int = 0, count: int = 240):
    """``count`` discs of radii 1.98-2 mm on a square lattice of 3.96 mm (each pressed into its
    neighbours by up to 2 % of a radius) in a 0.08 x 0.15 m box, added in a random order (so the
    user's order is not the grid's), shaken at ~5 cm/s and settling under gravity."""
    rng = np.random.default_rng(seed)
    b = WorldBuilder(materials=(MAT,), walls=box_walls(0.08, 0.15, kn_lateral=1e6, kn_platen=1e6,
                                                       ks=1e6, friction=0.4))
    cols = 18
    for k in rng.permutation(count):
        x, y = 0.004 + 0.00396 * (k % cols), 0.003 + 0.00396 * (k // cols)
        b.add_disc(radius=R * rng.uniform(0.99, 1.0), position=(x, y),
                   velocity=tuple(rng.normal(0.0, 0.05, 2)))
    return b.finalize(gravity=(0.0, -9.81))


def _pairs(c):
    return {(int(i), int(j)): k for k, (i, j) in enumerate(zip(c.disc_i, c.disc_j, strict=True))}


@pytest.mark.slow
def test_a_run_that_re_sorts_takes_the_steps_of_one_that_does_not(tmp_path):
    desc = _heap()
    kw = dict(dt=2e-5, skin=2e-4)
    plain = Simulation(desc, reorder_every=0, **kw)
    sorted_ = Simulation(desc, reorder_every=1, **kw)
    for s in (plain, sorted_):
        s.run(500)   # 23 rebuilds; not longer: the colliding discs amplify rounding ~100x per 500 steps
    assert sorted_.rebuild_count == plain.rebuild_count >= 3
    assert not sorted_.world.layout.identity          # the fields hold the bodies in another order
    assert plain.world.layout.identity
    a, b = plain.bodies(), sorted_.bodies()
    assert np.abs(a.position - b.position).max() < 1e-12
    assert np.abs(a.velocity - b.velocity).max() < 1e-9
    ca, cb = plain.contacts(), sorted_.contacts()
    pa, pb = _pairs(ca), _pairs(cb)
    assert set(pa) == set(pb) and len(pa) > 30
    ia, ib = (np.array([p[k] for k in sorted(pa)]) for p in (pa, pb))
    scale = np.abs(ca.shear_force).max()
    assert scale > 0
    assert np.abs(ca.shear_force[ia] - cb.shear_force[ib]).max() < 1e-9 * scale
    assert np.abs(ca.normal[ia] - cb.normal[ib]).max() < 1e-9
    wa, wb = plain.wall_contacts(), sorted_.wall_contacts()
    assert sorted(wa.disc.tolist()) == sorted(wb.disc.tolist()) and wa.disc.size > 5
    # the state names the user's discs: the list's rows give the same pairs
    for s in (plain, sorted_):
        start, disc, _ = s.neighbor_rows()
        owner = np.repeat(np.arange(start.size - 1), np.diff(start))
        assert {(min(i, j), max(i, j)) for i, j in zip(owner.tolist(), disc.tolist(), strict=True)} \
            >= set(pa if s is plain else pb)
    # a checkpoint continues bit for bit through re-sorts
    path = tmp_path / "sorted.npz"
    sorted_.save(path)
    sorted_.run(800)
    again = Simulation.load(path)
    assert again.reorder_every == 1
    again.run(800)
    end, got = sorted_.state_dict(), again.state_dict()
    assert [k for k in end if not np.array_equal(np.asarray(end[k]), np.asarray(got[k]))] == []
    for s in (plain, sorted_, again):
        s.destroy()


def test_remove_insert_and_motion_take_the_users_bodies():
    desc = _heap(seed=1)
    sim = Simulation(desc, dt=2e-5, skin=2e-4, reorder_every=1, reserve=(250, 250))
    sim.run(1500)
    assert not sim.world.layout.identity
    before = sim.bodies().position
    sim.remove([5, 17])
    after = sim.bodies().position
    assert np.array_equal(after, np.delete(before, [5, 17], axis=0))
    b = WorldBuilder(materials=(MAT,))
    b.add_disc(radius=0.95 * R, position=(0.05, 0.14))
    new = sim.insert(b)
    assert new.tolist() == [desc.body_count - 2]
    assert np.array_equal(sim.bodies().position[new[0]], [0.05, 0.14])
    sim.set_body_motion([3], velocity=(0.0, 0.5))
    assert np.array_equal(sim.bodies().velocity[3], [0.0, 0.5])
    sim.run(400)                                    # the inserted disc falls freely for now
    assert sim.bodies().position[new[0], 1] < 0.14
    assert sim.rebuild_count > 0
    sim.destroy()


def test_reset_after_a_re_sort_is_a_new_simulation():
    desc = _heap(seed=2)
    sim = Simulation(desc, dt=2e-5, skin=2e-4, reorder_every=1)
    sim.run(300)
    assert not sim.world.layout.identity
    sim.reset()
    assert sim.world.layout.identity and sim.rebuild_count == 1
    sim.run(300)
    fresh = Simulation(desc, dt=2e-5, skin=2e-4, reorder_every=1)
    fresh.run(300)
    a, b = sim.state_dict(), fresh.state_dict()
    for key in ("body_position", "body_velocity", "list_shear", "body_order", "rebuild_count"):
        assert np.array_equal(a[key], b[key]), key
    for s in (sim, fresh):
        s.destroy()


def test_the_order_is_a_function_of_the_positions():
    rng = np.random.default_rng(4)
    pos = rng.uniform(0, 1, (500, 2))
    pos[:10] = pos[10:20] = [0.55, 0.55]        # ties: 20 bodies in one place
    a = cell_order(pos, None, (0.0, 0.0), 0.1)
    b = cell_order(pos, rng.permutation(500), (0.0, 0.0), 0.1)
    row = np.floor(pos[:, 1] / 0.1).astype(int)
    for o in (a, b):
        assert sorted(o.tolist()) == list(range(500))
        assert np.all(np.diff(row[o]) >= 0)                                  # rows from the bottom
        same = np.diff(row[o]) == 0
        assert np.all(np.diff(pos[o, 0])[same] >= 0)                         # each row by x
    tied = [k for k in a.tolist() if k < 20]
    assert tied == sorted(tied)                      # ties in the current order (the identity)
    assert np.array_equal(a[row[a] != 5], b[row[b] != 5])   # away from the ties: the same order
    assert np.array_equal(cell_order(pos, a, (0.0, 0.0), 0.1), a)        # sorted stays sorted


@st.composite
def _lists(draw):
    b = draw(st.integers(1, 12))
    counts = draw(st.lists(st.integers(1, 3), min_size=b, max_size=b))
    start = np.concatenate([[0], np.cumsum(counts)])
    n = int(start[-1])
    order = np.array(draw(st.permutations(range(b))))
    rows = draw(st.lists(st.lists(st.integers(0, n - 1), max_size=4), min_size=n, max_size=n))
    return start, order, rows


@settings(max_examples=60, deadline=None)
@given(_lists())
def test_rows_go_between_the_numberings_and_back(case):
    start, order, rows = case
    lay = Layout(start, order)
    n = int(start[-1])
    row_start = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int32)
    disc = np.array([j for r in rows for j in r], np.int32)
    value = np.arange(disc.size, dtype=np.float64)
    s2, d2, v2 = lay.rows_out(row_start, disc, value)
    back = lay.rows_in(s2, d2, v2)
    assert all(np.array_equal(x, y) for x, y in zip(back, (row_start, disc, value), strict=True))
    # a row of field disc a to field disc j is a row of the user's disc_order[a] to disc_order[j]
    do = lay.disc_order if lay.disc_order is not None else np.arange(n)
    owner = np.repeat(np.arange(n), np.diff(row_start))
    got = sorted(zip(np.repeat(np.arange(n), np.diff(s2)).tolist(), d2.tolist(), v2.tolist(), strict=True))
    assert got == sorted(zip(do[owner].tolist(), do[disc].tolist(), value.tolist(), strict=True))
    # a body's discs stay contiguous and in their order
    for k, u in enumerate(order):
        assert do[lay.start[k]:lay.start[k + 1]].tolist() == list(range(start[u], start[u + 1]))


def test_oriented_rows_sit_where_the_half_list_looks():
    lay = Layout(np.arange(6), np.array([4, 3, 2, 1, 0]))    # field row k holds disc 4 - k
    # user rows: 0 -> 1 (shear 2, roll 5, image (1, 0)), 3 -> 4
    start, disc = np.array([0, 1, 1, 1, 2, 2]), np.array([1, 4])
    s, d, sh, ro, im = orient_rows(start, disc, np.array([2.0, 3.0]), np.array([5.0, 7.0]),
                                   np.array([[1, 0], [0, -1]]), lay, np.zeros(5, np.int32), half=True)
    # in field rows the pair (0, 1) is (4, 3): the half list keeps it at field row 3, the user's 1
    owner = np.repeat(np.arange(5), np.diff(s))
    assert sorted(zip(owner.tolist(), d.tolist(), sh.tolist(), ro.tolist(), map(tuple, im.tolist()),
                      strict=True)) == [(1, 0, 2.0, -5.0, (-1, 0)), (4, 3, 3.0, -7.0, (0, 1))]
    full = orient_rows(start, disc, np.array([2.0, 3.0]), np.array([5.0, 7.0]), None, lay,
                       np.zeros(5, np.int32), half=False)
    assert int(full[0][-1]) == 4 and full[4] is None            # both ends in a full list


def test_reorder_every_takes_a_count():
    with pytest.raises(ValueError, match="reorder_every"):
        Simulation(_heap(count=20), reorder_every=-1)


def _sheared_cell():
    """60 discs (2 mm +- 20 %) and 30 two-disc clumps in a 60 mm periodic cell sheared at 5 /s
    under a 1e5 Pa servo, in a random order; friction and rolling resistance, so every kind of
    row history (shear, rolling, the image across the boundary) crosses a re-sort."""
    rng = np.random.default_rng(5)
    mat = Material(density=2650.0, kn=1e7, ks=1e7, friction=0.5, restitution=0.5, rolling_friction=0.1)
    b = WorldBuilder(materials=[mat], cell=td.PeriodicCell(0.06, 0.06, shear_rate=5.0, pressure=1e5,
                                                            max_strain_rate=20.0))
    for k in rng.permutation(90):
        x, y = (k % 10 + 0.5) * 0.006, (k // 10 + 0.5) * 0.006
        r = 0.002 * rng.uniform(0.8, 1.2)
        if k % 3:
            b.add_disc(radius=r, position=(x, y), velocity=tuple(rng.normal(0, 0.05, 2)))
        else:
            m = 2650.0 * 2 * np.pi * (0.7 * r) ** 2
            b.add_body(disc_offset=[(-0.6 * r, 0.0), (0.6 * r, 0.0)], disc_radius=[0.7 * r, 0.7 * r], mass=m,
                       inertia=m * ((0.6 * r) ** 2 + 0.5 * (0.7 * r) ** 2), position=(x, y), angle=float(k))
    return b.finalize()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["serial", "parts"])
def test_a_sheared_cell_goes_on_through_a_re_sort(mode):
    """Compressed and sheared for 4000 steps, then re-sorted: the next 200 steps are those of
    the copy that was not, up to rounding; the rows across the boundary keep their images."""
    with Simulation(_sheared_cell(), mode=mode, parts=2 if mode == "parts" else None, reorder_every=0) as sim:
        sim.run(4000)
        state = sim.state_dict()
        with Simulation(_sheared_cell(), mode=mode, parts=2 if mode == "parts" else None,
                        reorder_every=0) as other:
            other.load_state_dict(state)
            assert other.reorder() and not other.world.layout.identity
            assert other.rebuild_count == sim.rebuild_count + 1
            sim.rebuild()                                   # the same rebuilds on both
            for s in (sim, other):
                s.run(200)
            a, b = sim.state_dict(), other.state_dict()
            assert np.abs(a["body_position"] - b["body_position"]).max() < 1e-12
            assert np.abs(a["cell"] - b["cell"]).max() <= 1e-9 * np.abs(a["cell"]).max()
            ca, cb = sim.contacts(), other.contacts()
            pa, pb = _pairs(ca), _pairs(cb)
            assert set(pa) == set(pb) and len(pa) > 60
            ia, ib = (np.array([p[k] for k in sorted(pa)]) for p in (pa, pb))
            for name in ("shear_force", "rolling_moment", "normal"):
                x, y = getattr(ca, name)[ia], getattr(cb, name)[ib]
                assert np.abs(x - y).max() <= 1e-9 * np.abs(x).max(), name
            assert np.any(ca.rolling_moment != 0)
