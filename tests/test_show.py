"""Force-chain capture, the --gif export, the window-free controller, the gallery and the live
window under Xvfb (everything headless; the window test needs Xvfb and xdotool)."""
import gc
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from _snapshots import synthetic_snapshot  # tests/_snapshots.py
from _xwindow import find_window, free_display, lines_until, needs_xvfb, pump, start_xvfb, stop

import taichidem.engine.runtime
from taichidem.sample.builder import WorldBuilder
from taichidem.scene.materials import Material
from taichidem.scene.walls import box_walls
from taichidem.show import frame_count_of, render_frame
from taichidem.show.snapshot import chain_pairs, snapshot_of

ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
KN = 1.0e8          # disc stiffness [N/m]; a disc pair is two springs in series: KN / 2
R = 0.01            # disc radius [m]
OVERLAP = 1.0e-3    # overlap of each touching disc pair [m]


@pytest.fixture(scope="module", autouse=True)
def taichi_cpu():
    return taichidem.engine.runtime.ensure_init(arch="cpu")


SQUARE = np.array([[-R, -2 * R], [R, -2 * R], [R, 2 * R], [-R, 2 * R]])  # outline, body frame


@pytest.fixture(scope="module")
def clumps():
    """Two bodies of two discs each (offsets (0, +-R)) with a 2R x 4R rectangle outline, in a
    1 m box far from the walls; ``place`` sets their distance and angles."""
    from taichidem.engine import Simulation
    b = WorldBuilder(materials=(Material(density=2650.0, kn=KN, ks=KN, friction=0.5),),
                     walls=box_walls(1.0, 1.0))
    for x in (0.5, 0.6):
        b.add_body(disc_offset=[[0.0, R], [0.0, -R]], disc_radius=[R, R], mass=1.0, inertia=1e-4,
                   position=(x, 0.5), edges=4, outline=SQUARE)
    sim = Simulation(b.finalize())
    world = sim.world
    yield world, sim
    sim.destroy()
    world.destroy()


def place(world, sim, gap_x, angles=(0.0, 0.0)):
    """Centres gap_x apart along x: with gap_x < 2R the facing discs touch pairwise (top-top,
    bottom-bottom); the diagonal pairs (distance >= 2.2 R) never do."""
    world.set_state(dict(body_position=np.array([[0.5, 0.5], [0.5 + gap_x, 0.5]]),
                         body_angle=np.asarray(angles, dtype=np.float64)))
    sim.rebuild()


@pytest.mark.slow
def test_two_clumps_give_one_chain_with_the_summed_force(clumps):
    """Two clumps touching at two disc pairs give ONE chain row (bodies 0-1) whose force is the
    sum of both pairs' kn x overlap = 2 x (KN/2) x 1 mm = 1e5 N (rel. 1e-9: f64 round-off of
    the positions)."""
    world, sim = clumps
    place(world, sim, 2 * R - OVERLAP)
    snap = snapshot_of(sim, caption="two clumps")
    assert snap.contact_body.tolist() == [[0, 1]]
    assert snap.contact_force[0] == pytest.approx(2 * 0.5 * KN * OVERLAP, rel=1e-9)
    assert snap.caption == "two clumps"
    assert snap.disc_count == 4 and snap.body_count == 2
    np.testing.assert_allclose(snap.body_position, [[0.5, 0.5], [0.5 + 2 * R - OVERLAP, 0.5]])


def test_no_contacts_no_chain_rows(clumps):
    """Two clumps 1 mm apart: the snapshot has no chain rows (shapes (0, 2) and (0,))."""
    world, sim = clumps
    place(world, sim, 2 * R + OVERLAP)
    snap = snapshot_of(sim)
    assert snap.contact_body.shape == (0, 2)
    assert snap.contact_force.shape == (0,)


def test_outlines_are_rotated_and_moved_to_the_body(clumps):
    """A body's outline in the snapshot is its body-frame outline rotated by the body angle and
    moved to its centroid (1e-12 m: f64 round-off)."""
    world, sim = clumps
    angle = np.array([math.pi / 2, 0.3])
    place(world, sim, 0.1, angle)
    snap = snapshot_of(sim, chains=False)
    for b in range(2):
        c, s = math.cos(angle[b]), math.sin(angle[b])
        expected = SQUARE @ np.array([[c, s], [-s, c]]) + snap.body_position[b]
        np.testing.assert_allclose(snap.body_outline[b], expected, atol=1e-12)


def test_chain_pairs_groups_and_sums_in_order():
    """chain_pairs merges (i, j) and (j, i) into one sorted row and sums its forces exactly
    (values chosen to be exact in binary)."""
    pairs, force = chain_pairs([1, 0, 3, 2, 5], [0, 1, 2, 3, 5], [1.0, 2.5, 4.0, 0.25, 9.0])
    assert pairs.tolist() == [[0, 1], [2, 3]]
    assert force.tolist() == [3.5, 4.25]


def test_segment_chains_group_by_body_and_wall():
    """segment_chains: one row per (body, wall), the normal forces summed, the contact point
    their force-weighted mean (the plain mean where the forces sum to 0)."""
    from taichidem.show.snapshot import segment_chains
    pairs, force, point = segment_chains([2, 0, 2, 2], [1, 0, 1, 0], [1.0, 2.0, 3.0, 0.0],
                                         [[0.0, 0.0], [1.0, 1.0], [4.0, 0.0], [5.0, 5.0]])
    assert pairs.tolist() == [[0, 0], [2, 0], [2, 1]]
    assert force.tolist() == [2.0, 0.0, 4.0]
    np.testing.assert_allclose(point, [[1.0, 1.0], [5.0, 5.0], [3.0, 0.0]])


def test_segment_wall_snapshot_draws_the_wall_and_its_chain():
    """A disc pressed on a tilted segment wall: the snapshot carries the wall's end points (as
    ``segment_loads``) and one chain from the disc to its contact point with the contact's
    kn x overlap; the frame is wall-coloured along the segment (samples every 5 % of its
    length, 45-60 % left out: the disc and its chain are there), and not without it."""
    import dataclasses

    import taichidem as td
    from taichidem.show.colours import WALL
    from taichidem.show.layout import frame_layout_of
    th = math.radians(25.0)
    a, b = np.array([0.2, 0.7]), np.array([0.2 + 0.6 * math.cos(th), 0.7 - 0.6 * math.sin(th)])
    wall = td.SegmentWall(points=[tuple(a), tuple(b)], kn=KN, ks=KN, friction=0.5)
    normal = np.array([math.sin(th), math.cos(th)])
    x = a + 0.5 * (b - a) + (R - 1e-4) * normal
    builder = WorldBuilder(materials=(Material(density=2650.0, kn=KN, ks=KN, friction=0.5),),
                           walls=box_walls(1.0, 1.0))
    builder.add_disc(radius=R, position=tuple(x))
    with td.Simulation(builder.finalize(gravity=(0.0, -9.81), segment_walls=[wall]),
                       dt=1e-7) as sim:
        sim.run(1)
        snap = snapshot_of(sim)
        contacts = sim.wall_contacts().segment_walls
        np.testing.assert_array_equal(snap.segments, sim.wall_loads().segment_walls.segments)
        np.testing.assert_allclose(snap.segments[0], [a, b], atol=1e-12)
    assert snap.contact_count == 0 and snap.segment_contact_count == 1
    assert snap.segment_contact_body.tolist() == [0]
    np.testing.assert_allclose(snap.segment_contact_point[0], contacts.point[0], rtol=1e-12)
    assert snap.segment_contact_force[0] == pytest.approx(0.5 * KN * 1e-4, rel=1e-6)
    image = render_frame(snap, height=600, force_threshold=0.0).astype(int)
    layout = frame_layout_of(snap, height=600)
    t = np.r_[np.arange(0.05, 0.45, 0.05), np.arange(0.6, 0.96, 0.05)]
    col, row = np.floor(layout.world_to_pixel(a + t[:, None] * (b - a))).astype(int).T
    assert (np.abs(image[row, col] - WALL).max(axis=-1) <= 3).all()
    blank = render_frame(dataclasses.replace(snap, segments=None), height=600).astype(int)
    assert (np.abs(blank[row, col] - WALL).max(axis=-1) > 3).all()


# ---------------------------------------------------------------------------------------------
# --gif
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_app_gif_has_consolidation_and_shear_frames(tmp_path):
    """--gif --frames 5 writes OUT/S-1/S-1.gif with exactly 4 consolidation + 5 shear = 9
    frames, 800 px high, all one size."""
    from PIL import Image

    from taichidem.show.capture import GIF_CONSOLIDATION_FRAMES, GIF_HEIGHT
    res = subprocess.run([sys.executable, "-m", "taichidem.apps.biaxial", "--preset", "tiny",
                          "--edges", "4", "--max-strain", "0.005", "--gif", "--frames", "5",
                          "--fps", "5", "--out", str(tmp_path), "--quiet"],
                         capture_output=True, text=True, timeout=300, env=ENV)
    assert res.returncode == 0, res.stderr[-2000:]
    path = tmp_path / "S-1" / "S-1.gif"
    assert GIF_CONSOLIDATION_FRAMES == 4
    assert frame_count_of(path) == 4 + 5
    with Image.open(path) as im:
        assert im.size[1] == GIF_HEIGHT == 800
        assert im.info.get("duration") == 200  # 5 fps
    assert f"gif:     {path}" in res.stdout


@pytest.mark.parametrize("args, word", [(["--frames", "0"], "--frames"), (["--fps", "0"], "--fps"),
                                        (["--frames", "2.5"], "--frames")])
def test_bad_gif_flags_exit_2(args, word, tmp_path):
    """Bad --frames / --fps values stop before any work with exit code 2, naming the flag."""
    res = subprocess.run([sys.executable, "-m", "taichidem.apps.biaxial", "--gif", *args,
                          "--out", str(tmp_path / "o")], capture_output=True, text=True,
                         timeout=60, env=ENV)
    assert res.returncode == 2 and word in res.stderr
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------
# The controller (no window)
# ---------------------------------------------------------------------------------------------
CHEAP = dict(growth_stages=4, growth_steps=50, settle_steps_max=0)  # toggling never steps
# Issue 5 asks for 50 switches. Each one builds a Simulation, and Taichi compiles the
# ~35 kernels of their new fields: about 1.2 CPU-s per switch with a warm offline cache, 5 CPU-s
# cold (measured, taichi 1.7.4 CPU). The invariants below are exact after every switch, so a
# leak of one tree per switch fails at the first; fewer switches would still catch it.
SWITCHES = 50


def live_trees() -> int:
    """Taichi field trees not yet destroyed (SNodeTree objects alive in this process)."""
    from taichi._snode.snode_tree import SNodeTree
    gc.collect()
    return sum(1 for o in gc.get_objects() if isinstance(o, SNodeTree) and not o.destroyed)


@pytest.mark.slow
def test_toggling_edges_rebuilds_and_frees_the_world():
    """50 switches 4 -> 6 -> 8 -> 0 -> 4 ...: each builds a new World and destroys the old; after
    the first round every world reuses a field slot of the pool (no new slot, no new field tree,
    no new compiled kernel), and each world starts from exactly the positions of a fresh
    controller with that edge count and seed (exact equality)."""
    import taichi as ti

    from taichidem.engine import compiled_kernel_count as compiled_instances
    from taichidem.engine import fields
    from taichidem.show.live import Controller
    prog = ti.lang.impl.get_runtime().prog
    c = Controller("tiny", 3, 4, sample_options=CHEAP)
    first = {4: c.simulation.world.state()["body_position"]}
    for n in (6, 8, 0, 4):  # every sample generated once (generation builds and frees worlds too)
        c.set_edges(n)
        first.setdefault(n, c.simulation.world.state()["body_position"])
    table, live = prog.get_snode_tree_size(), live_trees()
    slots, kernels = fields.pool_info()["created"], compiled_instances()
    in_use = fields.pool_info()["in_use"]  # this controller's world and other tests' worlds
    cycle = (6, 8, 0, 4)
    for k in range(SWITCHES):
        old_sim = c.simulation
        c.set_edges(cycle[k % 4])
        assert c.simulation is not old_sim and c.edges == cycle[k % 4]
        assert not old_sim.alive
        assert fields.pool_info()["in_use"] == in_use
        np.testing.assert_array_equal(c.simulation.world.state()["body_position"], first[c.edges])
    assert (prog.get_snode_tree_size(), live_trees()) == (table, live)
    assert (fields.pool_info()["created"], compiled_instances()) == (slots, kernels)
    assert c.build_count == 5 + SWITCHES
    c.destroy()
    assert fields.pool_info()["in_use"] == in_use - 1
    for n in (4, 6, 8, 0):  # fresh starts: own cache, so the sample is generated again
        fresh = Controller("tiny", 3, n, sample_options=CHEAP)
        np.testing.assert_array_equal(fresh.simulation.world.state()["body_position"], first[n])
        assert fresh.run.simulation.world.desc.body_edges[0] == n
        fresh.destroy()


@pytest.mark.slow
def test_key_m_puts_the_matched_discs_beside_the_n_gons():
    """m on hexagons: discs with the rolling friction that matches S-2 (docs/rolling.md), their
    curves under their own key; 0 back to plain discs; m on discs changes nothing."""
    from taichidem.presets import rolling_match
    from taichidem.show.live import Controller, curve_colour
    c = Controller("tiny", 1, 6, sample_options=CHEAP)
    try:
        assert c.handle_key("m") is None and c.edges == 0 and c.matched == 6
        sim = c.simulation
        assert sim.world.desc.materials[0].rolling_friction == rolling_match("tiny")[6] and sim.effects.rolling
        assert c.curve_key == -6 and -6 in c.curves and "mu_r=0.19" in c.sample_id
        assert curve_colour(-6) not in {curve_colour(n) for n in (4, 6, 8, 0)}
        c.handle_key("0")
        assert c.matched is None and not c.simulation.effects.rolling
        assert not c.match() and c.edges == 0
    finally:
        c.destroy()


@pytest.mark.slow
def test_controller_runs_the_protocol_and_handles_keys(tmp_path):
    """Advanced to the end, the controller's history rows equal BiaxialRun.consolidate() +
    shear() on the same sample bit for bit; space pauses, s writes a PNG, g/g writes a GIF of
    the frames in between, the window image is the frame plus a status band."""
    from taichidem.protocol.biaxial import BiaxialRun
    from taichidem.show.live import Controller, curve_colour
    c = Controller("tiny", 1, 4, max_strain=0.003, out=tmp_path)
    try:
        gif = c.toggle_recording()
        while not c.done:
            c.tick()
        c.toggle_recording()
        batch = BiaxialRun(c.sample_for(4), c.spec)
        batch.consolidate()
        batch.shear()
        assert len(c.run.rows) == len(batch.rows) == 6  # every 0.06 % to 0.3 %
        assert c.run.rows == batch.rows
        batch.destroy()
        assert frame_count_of(gif) == 1 + c.chunks
        assert c.handle_key(" ") is None and c.paused
        image = c.window_image()
        panel_width = round(0.55 * c.frame().shape[0])
        assert image.shape[0] == c.frame().shape[0] + 44
        assert image.shape[1] == c.frame().shape[1] + panel_width
        eps_a, q, eps_v = c.curves[4]   # the live curves are the test's history rows
        for column, key in ((eps_a, "eps_a"), (q, "q"), (eps_v, "eps_v")):
            assert column.tolist() == [r[key] for r in c.run.rows], key
        panel = image[:c.frame().shape[0], c.frame().shape[1]:]
        assert np.all(panel == curve_colour(4), axis=2).sum() > 50   # its line is drawn
        c.handle_key("s")
        assert len(list(tmp_path.glob("live-S-1-*.png"))) == 1
        assert c.handle_key("Escape") == "quit"
    finally:
        c.destroy()


def test_curves_panel_draws_one_line_per_edge_count():
    """Synthetic q and eps_v curves for n = 4 and discs: both colours are drawn, in each of the
    two plots (upper half: q, lower half: eps_v), and an empty curve draws nothing."""
    from taichidem.show.live import curve_colour, curves_panel
    e = np.linspace(0.0, 0.05, 30)
    curves = {4: (e, 2e6 * np.sqrt(e / 0.05), -0.5 * e + 8 * e ** 2),
              0: (e, 1e6 * np.sqrt(e / 0.05), -0.2 * e),
              6: (np.zeros(0), np.zeros(0), np.zeros(0))}
    img = curves_panel(curves, height=400, width=220, max_strain=0.05)
    assert img.shape == (400, 220, 3)
    for edges in (4, 0):
        hit = np.all(img == curve_colour(edges), axis=2)
        assert hit[:200].sum() > 30 and hit[200:].sum() > 30, edges
    assert not np.all(img == curve_colour(6), axis=2).any()


def test_gallery_puts_panels_side_by_side():
    """gallery_image: panels of one height side by side, width = panel widths + 8 px gaps."""
    from taichidem.apps.gallery import gallery_image
    shots = [synthetic_snapshot(12, e, seed=e, box=(0.1, 0.2)) for e in (4, 0)]
    view = (-0.01, 0.11, -0.01, 0.21)
    image = gallery_image(shots, view=view, height=300)
    panel = render_frame(shots[0], height=300, view=view)
    assert image.shape == (300, 2 * panel.shape[1] + 8, 3)
    assert image.dtype == np.uint8 and image.std() > 10


# ---------------------------------------------------------------------------------------------
# The window app
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("display", [None, ":987"])
def test_no_display_says_so_in_one_line(display, tmp_path):
    """Without a display (no $DISPLAY, or one no X server answers) --interactive prints one line
    that says so and suggests --gif, and exits with code 2, before any Taichi start."""
    env = {k: v for k, v in ENV.items() if k != "DISPLAY"}
    if display:
        env["DISPLAY"] = display
    res = subprocess.run([sys.executable, "-m", "taichidem.apps.biaxial", "--interactive",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=60, env=env)
    assert res.returncode == 2
    lines = [line for line in (res.stdout + res.stderr).splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert "display" in lines[0] and "--gif" in lines[0]


@pytest.mark.slow
@needs_xvfb
def test_window_switches_to_hexagons_on_key_6(tmp_path):
    """Under Xvfb, the key '6' sent by xdotool to the app's window switches the sample to
    hexagons (the app prints 'sample: S-2 n=6'), and Esc quits with exit code 0."""
    n = free_display(140, 240)
    xvfb = start_xvfb(n)
    app = None
    try:
        env = dict(ENV, DISPLAY=f":{n}")
        app = subprocess.Popen([sys.executable, "-m", "taichidem.apps.biaxial", "--interactive",
                                "--preset", "tiny", "--edges", "4", "--max-strain", "0.01",
                                "--threads", "2", "--out", str(tmp_path)],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        lines = pump(app)
        seen: list = []
        assert "n=4" in lines_until(lines, "sample:", 180, seen)
        lines_until(lines, "window:", 120, seen)
        window = find_window(f"pid {app.pid}", env)
        subprocess.run(["xdotool", "key", "--window", window, "6"], env=env, check=True, timeout=30)
        assert "sample: S-2 n=6" in lines_until(lines, "sample:", 180, seen)
        subprocess.run(["xdotool", "key", "--window", window, "Escape"], env=env, check=True,
                       timeout=30)
        assert app.wait(timeout=120) == 0, seen[-20:]
    finally:
        stop(app, xvfb)
