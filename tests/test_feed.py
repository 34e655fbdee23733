"""The inlet (taichidem.protocol.feed): bodies poured at a rate, each where it finds room, the
rest waiting; sizes and shapes as declared; the grid and capacity checked first; bad settings
refused naming the parameter."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import taichidem as td

BOX = 0.2


def _sim(inlet, *, reserve=(400, 400), max_radius=None, effects=None):
    b = td.WorldBuilder(materials=[td.Material(friction=0.3, restitution=0.3)], walls=td.box_walls(BOX, BOX))
    b.add_disc(radius=0.004, position=(0.1, 0.004))
    return td.Simulation(b.finalize(gravity=(0.0, -9.81), effects=effects), reserve=reserve,
                         max_radius=inlet.max_radius if max_radius is None else max_radius)


@pytest.mark.slow
def test_pours_at_its_rate_inside_its_region_at_its_sizes():
    """200 discs/s for 0.25 s, observed every 0.01 s into an open region: 50 bodies, none
    waiting, each entered inside the region with a diameter in [6, 10] mm and the inlet's
    velocity; the run then keeps every overlap small (nothing was placed on anything)."""
    inlet = td.Inlet((0.02, 0.18, 0.12, 0.19), 200.0, diameter=(0.006, 0.010), velocity=(0.0, -0.5), seed=3)
    entered = {}

    def look(sim):
        inlet(sim)
        b = sim.bodies()
        for k in inlet.indices:
            entered.setdefault(k, (b.position[k].copy(), b.velocity[k].copy()))
    with _sim(inlet) as sim:
        sim.run(duration=0.25 + 1e-9, observe=look, interval=0.01)
        assert inlet.inserted == 50 and inlet.waiting == 0
        r = sim.discs().radius[inlet.indices]
        assert r.min() >= 0.003 and r.max() <= 0.005
        c = sim.contacts()
        assert (c.overlap / np.minimum(sim.discs().radius[c.disc_i], sim.discs().radius[c.disc_j])).max() < 0.1
    for pos, vel in entered.values():
        assert 0.02 <= pos[0] <= 0.18 and 0.12 <= pos[1] <= 0.19
        assert vel[0] == 0.0 and vel[1] == pytest.approx(-0.5, abs=0.05)


def test_a_full_region_makes_the_feed_wait_and_it_catches_up():
    """A region two discs wide fed at 400 discs/s: it cannot take them as fast as they are due,
    so bodies wait (never an overlap refused); as gravity clears the region the debt is paid,
    and with total=30 the inlet stops at 30."""
    inlet = td.Inlet((0.09, 0.11, 0.17, 0.19), 400.0, diameter=(0.008, 0.009), total=30, seed=1)
    waited = []

    def feed(sim):
        inlet(sim)
        waited.append(inlet.waiting)
    with _sim(inlet) as sim:
        sim.run(duration=1.0, observe=feed, interval=0.005)
        assert max(waited) > 5
        assert inlet.inserted == 30 and inlet.waiting == 0
        assert sim.bodies().body_count == 31


@pytest.mark.slow
def test_polygon_clumps_of_the_paper():
    """Hexagon clumps poured into a disc scene compiled with clumps; without: refused, naming it."""
    inlet = td.Inlet((0.02, 0.18, 0.1, 0.19), 100.0, edges=6, diameter=(0.012, 0.016), seed=2)
    with _sim(inlet) as sim, pytest.raises(ValueError, match="effects=\\{'clumps': True\\}"):
        inlet(sim)
    with _sim(inlet, reserve=(50, 2000), effects={"clumps": True}) as sim:
        sim.run(duration=0.1 + 1e-9, observe=inlet, interval=0.02)
        assert inlet.inserted == 10
        assert set(sim.description.body_edges[inlet.indices].tolist()) == {6}


def test_the_grid_is_checked_naming_the_setting():
    """A grid made for smaller discs than the inlet pours: refused at the first call, naming
    max_radius (beyond the reserve, insert's own refusal names reserve=)."""
    inlet = td.Inlet((0.02, 0.18, 0.1, 0.19), 100.0, diameter=(0.006, 0.012))
    with _sim(inlet, max_radius=0.004) as sim, pytest.raises(ValueError, match=r"max_radius=inlet\.max_radius"):
        sim.run(duration=0.02, observe=inlet, interval=0.01)


@pytest.mark.parametrize("kw, words", [
    (dict(region=(0.1, 0.0, 0.1, 0.2)), "Inlet.region"),
    (dict(region="here"), "Inlet.region"),
    (dict(rate=0.0), "Inlet.rate"),
    (dict(rate=-1.0), "Inlet.rate"),
    (dict(diameter=(0.01, 0.005)), "Inlet.diameter max"),
    (dict(diameter=(0.0, 0.01)), "Inlet.diameter min"),
    (dict(diameter=(0.01, 0.5)), "does not fit"),
    (dict(edges=2), "edges must be 0"),
    (dict(total=-1), "Inlet.total"),
    (dict(velocity=(0.0, math.inf)), "Inlet.velocity y"),
    (dict(sizes="lognormal"), "Inlet.sizes"),
])
def test_bad_settings_are_refused(kw, words):
    args = dict(region=(0.0, 0.1, 0.0, 0.1), rate=10.0)
    args.update(kw)
    with pytest.raises(ValueError, match=words):
        td.Inlet(args.pop("region"), args.pop("rate"), **args)


@settings(max_examples=100, deadline=None)
@given(region=st.tuples(*[st.floats(allow_nan=True, allow_infinity=True)] * 4),
       rate=st.floats(allow_nan=True, allow_infinity=True))
def test_any_region_and_rate_is_an_inlet_or_one_value_error(region, rate):
    try:
        inlet = td.Inlet(region, rate, diameter=(1e-3, 2e-3))
    except ValueError as exc:
        assert "Inlet." in str(exc)
        return
    x0, x1, y0, y1 = inlet.region
    assert x1 > x0 and y1 > y0 and inlet.rate > 0 and math.isfinite(inlet.rate)
    assert inlet.due(0.0) == 0


# ---------------------------------------------------------------------------------------------
# Removal and the outlet
# ---------------------------------------------------------------------------------------------
def _bed_with_a_loner():
    """A frictional bed of 40 discs on the floor (local damping: it settles) and, added in the
    middle of them, one disc resting alone in the right corner, far from all (body 20)."""
    b = td.WorldBuilder(materials=[td.Material(friction=0.5, restitution=0.4)], walls=td.box_walls(BOX, BOX))
    rng = np.random.default_rng(4)
    for k in range(40):
        if k == 20:
            b.add_disc(radius=0.004, position=(0.195, 0.004))
        b.add_disc(radius=float(rng.uniform(0.003, 0.004)),
                   position=(0.006 + (k % 10) * 0.0078, 0.005 + (k // 10) * 0.0078))
    return b.finalize(gravity=(0.0, -9.81), local_damping=0.7)


@pytest.mark.slow
def test_removing_a_body_that_touches_nothing_leaves_the_rest_on_their_bytes(tmp_path):
    """Body 20 rests alone in a corner: taken out after 0.15 s, the other 40 go on bit for
    bit as in the run that kept it (renumbered: every pair keeps its shear spring, every row its
    order); a checkpoint of the shrunk scene continues bit for bit too."""
    desc = _bed_with_a_loner()
    with td.Simulation(desc, mode="serial") as kept:
        kept.run(duration=0.15)
        kept.run(3000)
        want = kept.bodies()
        others = np.arange(41) != 20
        want_pos, want_spin = want.position[others], want.spin[others]
    with td.Simulation(desc, mode="serial") as sim:
        sim.run(duration=0.15)
        assert sim.contacts().body_i.size > 30
        force_before = sim.discs().force[np.arange(41) != 20]   # a bed in contact, with shear history
        sim.remove([20])
        assert sim.bodies().body_count == 40 and sim.description.body_count == 40
        assert np.array_equal(sim.discs().force, force_before)   # the last step's, renumbered
        path = sim.save(tmp_path / "shrunk.npz")
        sim.run(3000)
        got = sim.bodies()
        assert np.array_equal(got.position, want_pos) and np.array_equal(got.spin, want_spin)
    with td.Simulation.load(path) as again:
        again.run(3000)
        assert np.array_equal(again.bodies().position, want_pos)


@pytest.mark.parametrize("bodies, words", [
    (list(range(41)), "at least one body"),
    ([41], "out of range"),
    ([-1], "out of range"),
    ([0.5], "integer body indices"),
])
def test_bad_removals_are_refused_and_change_nothing(bodies, words):
    with td.Simulation(_bed_with_a_loner()) as sim:
        before = sim.bodies().position.copy()
        with pytest.raises(ValueError, match=words):
            sim.remove(bodies)
        assert np.array_equal(sim.bodies().position, before)


@pytest.mark.slow
def test_outlet_takes_out_what_falls_into_it():
    """Ten discs dropped from 2..11 cm above an outlet band at the floor, a held disc in a
    corner: each is taken out once it reaches the band (removed 10, mass 10 m, the scene left
    with the held disc); the first goes at the free-fall time sqrt(2 h / g) within the
    observation interval."""
    b = td.WorldBuilder(materials=[td.Material(restitution=0.5)], walls=td.box_walls(BOX, BOX))
    b.add_disc(radius=0.004, position=(0.19, 0.19), kinematic=True)
    heights = 0.02 + 0.01 * np.arange(10)
    for k, h in enumerate(heights):
        b.add_disc(radius=0.004, position=(0.02 + 0.015 * k, 0.01 + h))
    desc = b.finalize(gravity=(0.0, -9.81))
    outlet = td.Outlet((0.0, BOX, 0.0, 0.01))
    with td.Simulation(desc) as sim:
        sim.run(duration=0.4, observe=outlet, interval=0.002)
        assert outlet.removed == 10 and sim.bodies().body_count == 1
        assert outlet.mass == pytest.approx(float(desc.body_mass[1:].sum()), rel=1e-12)
        assert outlet.log[0][0] == pytest.approx(math.sqrt(2 * heights[0] / 9.81), abs=0.0025)
        assert sum(n for _, n, _ in outlet.log) == 10


def test_outlet_region_is_checked():
    with pytest.raises(ValueError, match=r"Outlet\.region"):
        td.Outlet((0.0, 0.1, 0.1, 0.0))


@pytest.mark.slow
def test_the_inlet_keeps_clear_of_segment_walls_and_the_box():
    """A region crossed by a hopper side and reaching past the box: every body is placed clear
    of both (insert refuses nothing) and inside the box; a region wholly outside it is refused."""
    b = td.WorldBuilder(materials=[td.Material()], walls=td.box_walls(BOX, BOX))
    b.add_disc(radius=0.004, position=(0.15, 0.004))
    side = td.SegmentWall(points=[(0.0, 0.19), (0.09, 0.10)])
    inlet = td.Inlet((0.02, 0.25, 0.10, 0.19), 300.0, diameter=(0.006, 0.008), seed=5)
    desc = b.finalize(gravity=(0.0, -9.81), segment_walls=[side])
    with td.Simulation(desc, reserve=(400, 400), max_radius=inlet.max_radius) as sim:
        sim.run(duration=0.1 + 1e-9, observe=inlet, interval=0.01)
        assert inlet.inserted == 30
    with td.Simulation(desc, reserve=(400, 400), max_radius=inlet.max_radius) as sim, \
            pytest.raises(ValueError, match="outside the box"):
        td.Inlet((0.3, 0.4, 0.0, 0.1), 10.0, diameter=(0.006, 0.008))(sim)


@pytest.mark.slow
def test_a_pour_saved_with_its_inlet_and_outlet_goes_on_bit_for_bit(tmp_path):
    """A pour into a region too narrow for its rate (bodies wait, one particle drawn and waiting
    for room at the save), with an outlet band at the floor: saved at 0.2 s with the inlet's and
    the outlet's state in the checkpoint's meta, and continued for 0.2 s in a new simulation
    with new objects of the same settings, it ends on the bytes of the run that went on, with
    the same counts. Without the inlet's state the new inlet owes every body since t = 0 at
    once: the trap this closes."""
    def feeders():
        return (td.Inlet((0.09, 0.11, 0.17, 0.19), 400.0, diameter=(0.008, 0.009), seed=1),
                td.Outlet((0.0, BOX, 0.0, 0.02)))

    def both(inlet, outlet):
        return lambda sim: (inlet(sim), outlet(sim))

    inlet, outlet = feeders()
    path = tmp_path / "pour.npz"
    with _sim(inlet) as sim:
        sim.run(duration=0.2, observe=both(inlet, outlet), interval=0.005)
        assert inlet.waiting > 0 and inlet._next is not None
        sim.save(path, meta={"inlet": inlet.state_dict(), "outlet": outlet.state_dict()})
        sim.run(duration=0.2, observe=both(inlet, outlet), interval=0.005)
        expected = sim.state_dict()
        counts = (inlet.inserted, inlet.waiting, outlet.removed, outlet.mass)
    from taichidem.engine import checkpoint
    meta = checkpoint.meta_of(checkpoint.load(path))
    again, out_again = feeders()
    again.load_state_dict(meta["inlet"])
    out_again.load_state_dict(meta["outlet"])
    with td.Simulation.load(path) as sim:
        sim.run(duration=0.2, observe=both(again, out_again), interval=0.005)
        got = sim.state_dict()
    assert (again.inserted, again.waiting, out_again.removed, out_again.mass) == counts
    assert set(got) == set(expected)
    for key in expected:
        assert np.array_equal(np.asarray(got[key]), np.asarray(expected[key])), key
    fresh, _ = feeders()
    assert fresh.due(0.2) == 80 > meta["inlet"]["inserted"]


@pytest.mark.parametrize("damage, words", [
    ({}, "entry 'inserted' is missing"),
    (dict(inserted=-1), "inserted"),
    (dict(rng={"bit_generator": "nothing"}), "random generator state is damaged"),
    (dict(indices=None), r"Inlet\.load_state_dict"),
])
def test_a_damaged_inlet_state_is_refused_and_changes_nothing(damage, words):
    inlet = td.Inlet((0.0, 0.1, 0.0, 0.1), 10.0, diameter=(1e-3, 2e-3), seed=4)
    good = inlet.state_dict()
    d = {} if not damage else dict(good, **damage)
    with pytest.raises(ValueError, match=words):
        inlet.load_state_dict(d)
    assert inlet.state_dict() == good


@pytest.mark.parametrize("damage", [{}, dict(log=[[0.1, 2]]), dict(log=[["t", 1, 0.5]]), dict(removed=1.5)])
def test_a_damaged_outlet_state_is_refused_and_changes_nothing(damage):
    outlet = td.Outlet((0.0, 0.1, 0.0, 0.1))
    good = outlet.state_dict()
    with pytest.raises(ValueError, match=r"Outlet\.load_state_dict"):
        outlet.load_state_dict({} if not damage else dict(good, **damage))
    assert outlet.state_dict() == good
