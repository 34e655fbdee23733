"""The wall slots are kept for the discs near a wall only (``taichidem.engine.fields.WallSlots``),
and grow at the rebuild that finds more of them than they hold: a row of 1500 discs sliding on
the floor (every disc a wall candidate, in a slot that starts with room for 1024) gives each disc
bitwise the trajectory of the same disc alone, through rebuilds, the growth and a checkpoint.
"""
import math

import numpy as np
import pytest

from taichidem.engine import Simulation, fields
from taichidem.sample.builder import WorldBuilder
from taichidem.scene.materials import Material
from taichidem.scene.walls import box_walls

R, GAP, COUNT = 0.002, 0.006, 1500
MAT = Material(density=2600.0, kn=1e6, ks=1e6, friction=0.3)
Y = R - 2600.0 * math.pi * R * R * 9.81 / 1e6   # resting on the floor (wall kn 1e6 N/m)


def _row(count: int):
    """``count`` discs 6 mm apart in a row, resting on the floor of a frictional box, each
    sliding along x at its own speed (no disc touches another)."""
    width = GAP * (count + 1)
    b = WorldBuilder(materials=(MAT,), walls=box_walls(width, 0.05, kn_lateral=1e6, kn_platen=1e6,
                                                       ks=1e6, friction=0.3))
    for k in range(count):
        b.add_disc(radius=R, position=(GAP * (k + 1), Y), velocity=(0.05 + 0.01 * (k % 7), 0.0))
    return b.finalize(gravity=(0.0, -9.81))


@pytest.mark.slow
def test_a_row_on_the_floor_grows_its_wall_slots_and_every_disc_keeps_its_bytes(tmp_path):
    row = Simulation(_row(COUNT), dt=2e-6, skin=2e-5)
    assert fields.wall_slot_capacity(row.slot.disc_capacity) == 1024   # what a slot of 1500 discs starts with
    assert row.slot.wall_slots.capacity >= COUNT        # the first rebuild grew them
    row.run(600)
    assert row.rebuild_count > 3                        # the springs went through rebuilds
    assert len(row.wall_contacts().disc) == COUNT       # every disc on the floor
    path = tmp_path / "row.npz"
    row.save(path)
    row.run(200)
    end = row.world.state()
    # the same disc alone in the same box, at three of the 7 starting speeds
    for k in (0, 3, 6):
        b = WorldBuilder(materials=(MAT,), walls=_row(COUNT).walls)
        b.add_disc(radius=R, position=(GAP * (k + 1), Y), velocity=(0.05 + 0.01 * k, 0.0))
        alone = Simulation(b.finalize(gravity=(0.0, -9.81)), dt=2e-6, skin=2e-5)
        alone.run(800)
        a = alone.world.state()
        for key in ("body_position", "body_velocity", "body_spin"):
            assert np.array_equal(a[key][0], end[key][k]), (k, key)
        alone.destroy()
    # and the checkpoint taken after the growth continues bit for bit
    again = Simulation.load(path)                       # a new slot: loading grows its wall slots
    assert again.slot.wall_slots.capacity >= COUNT
    again.run(200)
    for key in ("body_position", "body_velocity", "body_spin"):
        assert np.array_equal(again.world.state()[key], end[key]), key
