"""Two kinematic (held or driven) bodies never form a contact: a contact between them moves
nothing, so it is not computed, listed, counted in the unbalanced-force ratio or drawn.

The case of the report behind it: a floor of held discs overlapping each other by 0.4 r carried
contacts of ~200 N against the grains' ~0.5 N, so the unbalanced ratio of a bed still settling
fell below 1e-3 and ``run_until(unbalanced=1e-3)`` stopped it early.
"""
import numpy as np
import pytest

import taichidem as td
from taichidem.studies.accuracy.metrics import brute_force_contacts

R = 0.004


def _bed(*, floor_overlap=0.4, grains=12):
    mat = td.Material(density=2650.0, kn=1e6, ks=1e6, friction=0.5)
    b = td.WorldBuilder(materials=[mat], walls=td.box_walls(0.12, 0.12, kn_lateral=1e6, kn_platen=1e6))
    pitch = 2 * R * (1 - floor_overlap / 2)   # neighbours overlap by floor_overlap x R
    x = R
    while x < 0.12 - R:
        b.add_disc(radius=R, position=(x, R), kinematic=True)
        x += pitch
    for k in range(grains):
        b.add_disc(radius=0.9 * R, position=(0.01 + 0.0085 * (k % 12), 0.03 + 0.0085 * (k // 12)))
    return b.finalize(gravity=(0.0, -9.81), local_damping=0.5)


@pytest.mark.slow
def test_held_pairs_are_not_contacts():
    """The contact list is the brute-force one less the pairs of two held bodies, which the
    floor has many of; held-free contacts stay."""
    with td.Simulation(_bed(), max_overlap=0.5) as sim:
        sim.run(200)
        held = np.asarray(sim.world.desc.body_kinematic, bool)
        c = sim.contacts()
        listed = {(int(i), int(j)) for i, j in zip(c.disc_i, c.disc_j)}
        assert not any(held[c.body_i] & held[c.body_j])
        pos, rad = sim.discs().position, sim.world.radius_np
        n = rad.size
        every = {(int(code // n), int(code % n)) for code in brute_force_contacts(pos, rad, sim.world.desc.disc_body)}
        held_pairs = {p for p in every if held[p[0]] and held[p[1]]}
        assert len(held_pairs) > 10
        assert listed == every - held_pairs


def test_a_bed_on_a_held_floor_is_settled_when_run_until_says_so():
    """Grains dropped on an overlapping held floor: run_until(unbalanced=1e-3) returns with the
    grains at rest (speed under 1 mm/s), not while they are still falling."""
    with td.Simulation(_bed(), max_overlap=0.5) as sim:
        sim.run_until(unbalanced=1e-3, steps=300_000, check_interval=500)
        held = np.asarray(sim.world.desc.body_kinematic, bool)
        speed = np.linalg.norm(sim.bodies().velocity[~held], axis=1)
        assert sim.step_count > 500
        assert speed.max() < 1e-3, (sim.step_count, speed.max())
        assert sim.unbalanced_ratio() <= 1e-3
