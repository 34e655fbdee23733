"""The viewer (taichidem.show.viewer, taichidem.show.window, python -m taichidem.apps.view): colour
modes, click-to-inspect, saved series played back as they were, the app's refusals, and a real
window under Xvfb answering a click."""
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from _xwindow import find_window, free_display, lines_until, needs_xvfb, pump, start_xvfb, stop

import taichidem as td
from taichidem.show.viewer import COLOUR_MODES, Viewer, frame_of, read_frame, recorded_series

ENV = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")


def _scene():
    """Discs and two square clumps on a floor, one disc thrown fast and spinning."""
    b = td.WorldBuilder(materials=[td.Material(friction=0.3)], walls=td.box_walls(0.2, 0.1))
    sq = td.clump_from_polygon(np.array([[-0.008, -0.008], [0.008, -0.008], [0.008, 0.008], [-0.008, 0.008]]),
                               0.004)
    for k in range(6):
        b.add_disc(radius=0.006, position=(0.02 + 0.025 * k, 0.007))
    b.add_clump(sq, position=(0.05, 0.03))
    b.add_clump(sq, position=(0.12, 0.03), angle=0.3)
    fast = b.add_disc(radius=0.006, position=(0.17, 0.06), velocity=(-0.5, 0.0), spin=20.0)
    return b.finalize(gravity=(0.0, -9.81)), fast


@pytest.fixture(scope="module")
def sim():
    desc, _ = _scene()
    with td.Simulation(desc) as s:
        s.run(300)
        yield s


def test_colour_modes_draw_what_they_name(sim):
    """Each mode gives its own picture of the same frame; in the speed mode the fast disc's
    pixel has another colour than a resting disc's; a mode not in the list is refused."""
    frame = frame_of(sim)
    viewer = Viewer(height=300)
    images = {}
    for mode in COLOUR_MODES:
        viewer.set_colour(mode)
        images[mode] = viewer.image(frame)
    for a in COLOUR_MODES:
        for b in COLOUR_MODES:
            if a < b:
                assert images[a].shape == images[b].shape
                assert not np.array_equal(images[a], images[b]), (a, b)
    viewer.set_colour("velocity")
    viewer.image(frame)
    lay = viewer._layout
    speed = np.hypot(*frame.velocity.T)
    fast, slow = int(np.argmax(speed)), int(np.argmin(speed))
    px = [lay.world_to_pixel(frame.snapshot.body_position[k]).astype(int) for k in (fast, slow)]
    img = images["velocity"]
    assert not np.array_equal(img[px[0][1], px[0][0]], img[px[1][1], px[1][0]])
    with pytest.raises(ValueError, match="colour='rainbow'"):
        viewer.set_colour("rainbow")


def test_click_inspects_the_body_under_the_pointer(sim):
    """A pixel on a body's centroid names that body with its own numbers (edges, radius,
    velocity, spin as the simulation reports them); empty space and pixels off the view name
    nothing."""
    frame = frame_of(sim)
    viewer = Viewer(height=400)
    viewer.image(frame)
    bodies = sim.bodies()
    for b in range(bodies.body_count):
        col, row = viewer._layout.world_to_pixel(bodies.position[b])
        info = viewer.inspect(frame, col, row)
        assert info is not None and info["body"] == b
        assert info["velocity"] == tuple(bodies.velocity[b].tolist())
        assert info["spin"] == float(bodies.spin[b])
        assert info["edges"] == int(sim.description.body_edges[b])
        assert f"body {b} " in viewer.describe(info)
    col, row = viewer._layout.world_to_pixel((0.1, 0.095))   # under the lid, above everything
    assert viewer.inspect(frame, col, row) is None
    assert viewer.inspect(frame, -50, -50) is None
    assert viewer.describe(None) == "nothing here"


def test_contacts_per_body_sum_the_chains(sim):
    """A body's contact count and force are those of its chains (body pairs; segment walls too)."""
    frame = frame_of(sim)
    snap = frame.snapshot
    for b in range(snap.body_count):
        mine = (snap.contact_body == b).any(axis=1)
        assert frame.contacts[b] == int(mine.sum())
        assert frame.contact_force[b] == pytest.approx(float(snap.contact_force[mine].sum()), rel=1e-12)


def _series(tmp_path):
    pytest.importorskip("meshio")
    desc, _ = _scene()
    frames = []
    with td.Simulation(desc) as s:
        series = td.VtkSeries(tmp_path / "run" / "S-1", "frames")
        for _ in range(3):
            s.run(150)
            series.append(s)
            frames.append((s.time, frame_of(s), s.bodies()))
        series.close()
    return frames


@pytest.mark.slow
def test_saved_series_play_back_as_they_were(tmp_path):
    """A VtkSeries of three frames is found under the run folder with its times, and each frame
    read back has the simulation's disc positions, radii, body velocities and spins (clumps from
    their polygon cells), polygon centroids and force chains."""
    frames = _series(tmp_path)
    found = recorded_series(tmp_path / "run")
    assert list(found) == ["S-1/frames"]
    rows = found["S-1/frames"]
    assert [t for t, _ in rows] == pytest.approx([t for t, _, _ in frames], rel=1e-15)
    for (t, path), (_, live, bodies) in zip(rows, frames, strict=True):
        got = read_frame(path, t)
        assert np.allclose(got.snapshot.disc_position, live.snapshot.disc_position, rtol=0, atol=1e-15)
        assert np.array_equal(got.snapshot.disc_radius, live.snapshot.disc_radius)
        assert np.allclose(got.velocity, bodies.velocity, rtol=0, atol=1e-12)
        assert np.allclose(got.spin, bodies.spin, rtol=0, atol=1e-12)
        assert np.array_equal(got.snapshot.body_edges, live.snapshot.body_edges)
        assert np.allclose(got.snapshot.body_position, live.snapshot.body_position, rtol=0, atol=1e-9)
        assert got.snapshot.contact_count == live.snapshot.contact_count
        assert np.allclose(np.sort(got.snapshot.contact_force), np.sort(live.snapshot.contact_force), rtol=1e-9)


def _app(*args, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "taichidem.apps.view", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env or ENV)


def test_view_app_writes_pngs_without_a_window(tmp_path):
    _series(tmp_path)
    res = _app(tmp_path / "run", "--png", tmp_path / "png", "--colour", "spin", "--height", "240")
    assert res.returncode == 0, res.stderr
    pngs = sorted((tmp_path / "png").glob("*.png"))
    assert len(pngs) == 3 and all(p.stat().st_size > 0 for p in pngs)
    assert "3 frames" in res.stdout


@pytest.mark.slow
@pytest.mark.parametrize("case", ["no series", "not a folder", "bad colour", "no display", "damaged",
                                  "damaged walls"])
def test_view_app_refuses_in_one_line(case, tmp_path):
    """Bad input is one line naming it and exit code 2, no traceback."""
    env = {k: v for k, v in ENV.items() if k != "DISPLAY"}
    folder = tmp_path / "run"
    folder.mkdir()
    args: list = [folder]
    if case == "not a folder":
        args = [tmp_path / "nothing"]
    elif case == "bad colour":
        args += ["--colour", "rainbow"]
    elif case in ("no display", "damaged", "damaged walls"):
        _series(tmp_path)
        if case.startswith("damaged"):
            first = recorded_series(folder)["S-1/frames"][0][1]
            (first.with_name(first.stem + "_walls.vtu") if case == "damaged walls" else first).write_bytes(b"<VTK")
            args += ["--png", tmp_path / "png"]
    res = _app(*args, env=env)
    assert res.returncode == 2, res.stdout + res.stderr
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    want = {"no series": "no ParaView series", "not a folder": "not a folder", "bad colour": "--colour",
            "no display": "--png", "damaged": "not a taichidem VTK frame",
            "damaged walls": "a file beside it is not a taichidem VTK frame part"}[case]
    assert want in lines[0], lines[0]


def test_show_without_a_display_says_so(sim, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="no display"):
        td.show(sim, steps=10)


SHOW_SCRIPT = textwrap.dedent('''
    import sys
    sys.path.insert(0, {tests!r})
    import taichidem as td
    from taichidem.show.viewer import Viewer, frame_of
    from test_viewer import _scene
    desc, fast = _scene()
    with td.Simulation(desc) as sim:
        sim.run(300)
        v = Viewer(height=400)
        v.image(frame_of(sim))
        col, row = v._layout.world_to_pixel(sim.bodies().position[0])
        print(f"pixel: {{int(col)}} {{int(row)}}", flush=True)
        td.show(sim, steps_per_frame=1, height=400, colour="body")
        print("closed", flush=True)
''')


@pytest.mark.slow
@needs_xvfb
def test_show_window_answers_a_click_and_escape(tmp_path):
    """Under Xvfb, td.show opens a window; a click on body 0 (paused first, so it stays there)
    prints 'inspect: body 0', and Esc closes it (the script goes on)."""
    n = free_display(240, 340)
    xvfb = start_xvfb(n)
    app = None
    try:
        env = dict(ENV, DISPLAY=f":{n}")
        script = tmp_path / "show.py"
        script.write_text(SHOW_SCRIPT.format(tests=os.path.dirname(__file__)))
        app = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, env=env, cwd=tmp_path)
        lines = pump(app)
        seen: list = []
        col, row = (int(v) for v in lines_until(lines, "pixel:", 180, seen).split()[1:3])
        lines_until(lines, "window:", 120, seen)
        window = find_window(f"pid {app.pid}", env)
        subprocess.run(["xdotool", "key", "--window", window, "space"], env=env, check=True, timeout=30)
        time.sleep(0.5)
        subprocess.run(["xdotool", "mousemove", "--window", window, str(col), str(row), "click", "1"],
                       env=env, check=True, timeout=30)
        assert "inspect: body 0 " in lines_until(lines, "inspect:", 60, seen)
        subprocess.run(["xdotool", "key", "--window", window, "Escape"], env=env, check=True, timeout=30)
        lines_until(lines, "closed", 60, seen)
        assert app.wait(timeout=60) == 0, seen[-20:]
    finally:
        stop(app, xvfb)


def test_segment_walls_go_into_the_frames_and_come_back(tmp_path):
    """A scene with a segment wall (a vee floor) writes NAME_segments.vtu, one line cell per
    segment with its wall's index, as part 3 of the series; the viewer reads the segments back
    where the simulation has them."""
    meshio = pytest.importorskip("meshio")
    b = td.WorldBuilder(materials=[td.Material()], walls=td.box_walls(0.2, 0.1))
    b.add_disc(radius=0.005, position=(0.05, 0.06))
    floor = td.SegmentWall(points=[(0.01, 0.04), (0.1, 0.02), (0.19, 0.04)], name="vee")
    with td.Simulation(b.finalize(gravity=(0.0, -9.81), segment_walls=[floor])) as sim:
        sim.run(100)
        series = td.VtkSeries(tmp_path, "vee")
        written = series.append(sim)
        series.close()
        want = sim.wall_loads().segment_walls.segments
    assert [p.name for p in written] == ["vee_0000.vtu", "vee_0000_walls.vtu", "vee_0000_segments.vtu"]
    assert 'part="3" file="vee_0000_segments.vtu"' in (tmp_path / "vee.pvd").read_text()
    mesh = meshio.read(written[2])
    assert mesh.cells[0].data.shape == (2, 2) and mesh.cell_data["wall"][0].tolist() == [0, 0]
    assert np.allclose(read_frame(written[0]).snapshot.segments, want, rtol=0, atol=1e-15)
    assert list(recorded_series(tmp_path)) == ["vee"]
