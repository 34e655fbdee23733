"""Exports (docs/exports.md): ParaView files read back with meshio, LAMMPS files parsed back,
the export app's refusals, and the cross-check of the contact law against LAMMPS on the same
packings (run when a LAMMPS executable is found: $TAICHIDEM_LMP, ``lmp`` on PATH, or the
project machine's install; otherwise skipped with the reason printed as a warning).

The cross-check starts both codes from the same state: a packing's positions at rest, shear
springs empty, walls fixed, no damping. The exported velocities are taichidem's (zero) moved
half a step forward by the first force (taichidem.record.lammps), so LAMMPS's velocity Verlet
and taichidem's leapfrog take the same positions (the same second-order Stormer-Verlet scheme);
what is left between them is
- roundoff for discs, and for clumps LAMMPS's quaternion update (Richardson iteration) against
  taichidem's exact planar angle update: checked with friction off;
- with friction, the lever arm of the spin in the slip velocity: LAMMPS takes the full radius r
  (radi omega_i + radj omega_j), taichidem the contact point at r - overlap/2 (as both take for
  the torque). That changes the spin part of each slip increment by the fraction
  overlap / (2 r), so a summed force may differ by about that fraction (force-weighted mean
  over the contacts) of the summed shear force: the stated tolerance after 200 steps.
After 20,000 steps the trajectories have parted (a granular packing is chaotic); the mean
stress, averaged over the run, agrees within 1 %.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

meshio = pytest.importorskip("meshio", reason="meshio (the [export] extra) is not installed")

import taichidem as td  # noqa: E402
from taichidem.engine import checkpoint  # noqa: E402
from taichidem.record import lammps, vtk  # noqa: E402

# the lmp of this environment (pip install -e ".[lammps]"), then the project machine's LAMMPS
LMP_INSTALLS = (str(Path(sys.executable).parent / "lmp"), "~/.cache/peers/lammps/venv/bin/lmp")
SPEC = dict(width=0.06, height=0.12)                     # the tiny preset's box


# ---- samples ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def disc_run():
    """The tiny-preset disc sample, consolidated to 0.8 MPa (servo, local damping 0.7)."""
    run = td.BiaxialRun(td.make_sample(td.SampleSpec(edges=0, **SPEC)),
                        td.BiaxialSpec(max_strain=0.004, record_strain=0.001))
    run.consolidate()
    yield run
    run.destroy()


@pytest.fixture(scope="module")
def clump_sample():
    """A tiny-preset hexagon-clump sample as generated (placed, grown, settled)."""
    return td.make_sample(td.SampleSpec(edges=6, **SPEC))


def _rest(desc, state, dt, *, friction=None):
    """(world, sim) of ``desc`` at the positions of ``state`` (a World.state()), at rest:
    no velocity, no spin, empty shear springs, walls fixed, no damping (friction replaced if
    given)."""
    from taichidem.engine.simulation import Simulation
    desc = desc.with_options(local_damping=0.0)
    if friction is not None:
        desc = desc.with_options(materials=tuple(dataclasses.replace(m, friction=friction)
                                                 for m in desc.materials))
        if friction == 0 and desc.disc_count == desc.body_count:
            desc = desc.with_options(effects_forced=(("rotation", False),))
    sim = Simulation(desc, dt=dt, allow_unstable_dt=True, max_overlap=None)  # a packed sample
    world = sim.world
    world.set_state(dict(body_position=state["body_position"], body_angle=state["body_angle"],
                         body_velocity=np.zeros_like(state["body_velocity"]),
                         body_spin=np.zeros_like(state["body_spin"]),
                         wall_position=state["wall_position"], wall_velocity=np.zeros(4)))
    return world, sim


def _disc_rest(disc_run, **kw):
    return _rest(disc_run.simulation.world.desc, disc_run.simulation.world.state(), disc_run.simulation.dt, **kw)


def _clump_rest(clump_sample, *, past_right_wall: float | None = None, **kw):
    """(world, sim) of the clump sample as generated, at rest; with ``past_right_wall``
    the right wall moved in until the right-most disc centre lies that far [m] beyond it, and
    at least twice as far as any centre lies beyond another wall (the deepest crossing)."""
    from taichidem.engine.simulation import Simulation
    desc = clump_sample.description
    with Simulation(desc, safety=0.5, max_overlap=None) as probe:
        dt, state = probe.dt, probe.world.state()
    if past_right_wall is not None:
        pos, walls = state["disc_position"], state["wall_position"]
        crossed = max(0.0, float(np.max(walls[0] - pos[:, 0])), float(np.max(pos[:, 1] - walls[3])),
                      float(np.max(walls[2] - pos[:, 1])))
        walls[1] = pos[:, 0].max() - max(past_right_wall, 2.0 * crossed)
    return _rest(desc, state, dt, **kw)


# ---- ParaView ------------------------------------------------------------------------------
def test_vtk_frame_reads_back_equal_to_the_state(disc_run, tmp_path):
    """meshio reads the discs and walls files back: one point per disc, one line per contact,
    four wall lines; every field finite and equal to the state's."""
    st = disc_run.simulation
    written = td_save = vtk.save_vtk(tmp_path / "frame.vtu", disc_run.simulation)
    assert [p.name for p in td_save] == ["frame.vtu", "frame_walls.vtu"]  # no clumps: no clumps file
    m = meshio.read(written[0])
    now = st.world.state()
    c = st.contacts(now)
    assert m.points.shape == (st.world.disc_count, 3) and np.all(m.points[:, 2] == 0)
    np.testing.assert_array_equal(m.points[:, :2], now["disc_position"])
    assert [b.type for b in m.cells] == ["line"] and m.cells[0].data.shape == (c.contact_count, 2)
    np.testing.assert_array_equal(m.cells[0].data, np.stack([c.disc_i, c.disc_j], axis=1))
    for name, values in m.point_data.items():
        assert np.all(np.isfinite(values)), name
    for name, blocks in m.cell_data.items():
        assert np.all(np.isfinite(blocks[0])), name
    np.testing.assert_array_equal(m.point_data["radius"], st.world.radius_np)
    np.testing.assert_array_equal(m.point_data["body"], st.world.desc.disc_body)
    np.testing.assert_array_equal(m.point_data["velocity"][:, :2], now["body_velocity"])  # discs: v of the body
    np.testing.assert_array_equal(m.point_data["spin"], now["body_spin"])
    np.testing.assert_array_equal(m.point_data["contact_force"][:, :2], now["disc_force"])
    np.testing.assert_array_equal(m.cell_data["normal_force"][0], c.normal_force)
    np.testing.assert_array_equal(m.cell_data["shear_force"][0], c.shear_force)
    mu = st.world.desc.materials[0].friction
    sliding = m.cell_data["sliding"][0]
    assert np.all(np.abs(c.shear_force[sliding == 1]) >= mu * c.normal_force[sliding == 1] * (1 - 1e-9))
    assert np.all(np.abs(c.shear_force[sliding == 0]) < mu * c.normal_force[sliding == 0])
    assert np.any(c.shear_force != 0)  # a consolidated frictional sample has shear springs
    w = meshio.read(written[1])
    assert w.cells[0].type == "line" and w.cells[0].data.shape == (4, 2)
    np.testing.assert_array_equal(w.cell_data["force"][0], st.wall_loads().box_force)
    np.testing.assert_array_equal(w.cell_data["position"][0], now["wall_position"])
    xl, xr, yb, yt = now["wall_position"]
    ends = w.points[w.cells[0].data][:, :, :2]
    np.testing.assert_array_equal(ends[0], [[xl, yb], [xl, yt]])   # left wall spans the box
    np.testing.assert_array_equal(ends[3], [[xl, yt], [xr, yt]])   # top wall


@pytest.mark.slow
def test_vtk_clump_outlines_in_world_coordinates(clump_sample, tmp_path):
    """The clumps file has one polygon per clump, its vertices the polygon moved to the body's
    pose (area = the body's true area), its fields the body's; disc velocities include spin."""
    world, sim = _clump_rest(clump_sample)
    try:
        rng = np.random.default_rng(3)
        s = world.state()
        spin = rng.normal(0, 5.0, world.body_count)
        world.set_state(dict(body_velocity=rng.normal(0, 0.1, (world.body_count, 2)), body_spin=spin))
        paths = vtk.save_vtk(tmp_path / "c.vtu", sim)
        assert [p.name for p in paths] == ["c.vtu", "c_walls.vtu", "c_clumps.vtu"]
        now = world.state()
        m = meshio.read(paths[2])
        desc = world.desc
        count = sum(len(b.data) for b in m.cells)
        assert count == world.body_count and {b.type for b in m.cells} == {"polygon"}
        for block, body in zip(m.cells, m.cell_data["body"]):
            for verts, b in zip(block.data, body):
                poly = m.points[verts][:, :2]
                th = now["body_angle"][b]
                rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
                expected = desc.body_outline[b] @ rot.T + now["body_position"][b]
                np.testing.assert_allclose(poly, expected, rtol=0, atol=1e-15)
                x, y = poly[:, 0], poly[:, 1]
                area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
                assert area == pytest.approx(desc.body_area[b], rel=1e-12)
        d = meshio.read(paths[0])
        lever = now["disc_position"] - now["body_position"][desc.disc_body]
        v = now["body_velocity"][desc.disc_body] + now["body_spin"][desc.disc_body][:, None] * \
            np.stack([-lever[:, 1], lever[:, 0]], axis=1)
        np.testing.assert_allclose(d.point_data["velocity"][:, :2], v, rtol=1e-13, atol=1e-15)
        assert s["body_position"].shape[0] == world.body_count
    finally:
        world.destroy()


def test_vtk_capture_follows_the_gif_frames(tmp_path):
    """A biaxial run driven through VtkCapture: generated, consolidation, consolidated and one
    frame per shear target, each a valid file set; the .pvd is valid after every frame."""
    sample = td.make_sample(td.SampleSpec(edges=0, **SPEC))
    run = td.BiaxialRun(sample, td.BiaxialSpec(max_strain=0.002, record_strain=0.001,
                                               check_interval=250))
    try:
        cap = vtk.VtkCapture(tmp_path / "vtk", "S-4", max_strain=0.002, frames=2)
        cap.start(run.simulation)
        seen = []

        def on_event(event):
            cap.on_event(event, run.simulation)
            if cap.frame_count:
                root = ET.parse(cap.path).getroot()  # a valid index after every event
                seen.append(len(root.find("Collection")))

        run.run(on_event=on_event)
        assert cap.close() == cap.path
        checks = run.consolidation_steps // 250
        root = ET.parse(cap.path).getroot()
        entries = root.find("Collection")
        times = [float(e.get("timestep")) for e in entries if e.get("part") == "0"]
        # as generated, at most two during consolidation, consolidated, two shear frames
        assert cap.frame_count == len(times) == cap.series.frames
        assert 4 <= cap.frame_count <= 6 and (checks < 3 or cap.frame_count == 6)
        assert times == sorted(times) and len(set(times)) == len(times)
        assert all(e.get("part") in ("0", "1") for e in entries)  # discs and walls: no clumps
        for e in entries:
            f = tmp_path / "vtk" / e.get("file")
            assert meshio.read(f).points.shape[0] in (run.simulation.world.disc_count, 8)
        assert seen == sorted(seen)
        assert not list((tmp_path / "vtk").glob("*.tmp"))
    finally:
        run.destroy()


# ---- LAMMPS files ----------------------------------------------------------------------------
def test_lammps_files_parse_back(clump_sample, tmp_path):
    """The data file gives every disc its position and its unit-thickness mass rho pi r^2; the
    rigid-body file the polygon's mass, centroid and inertia; the velocities are half a step
    ahead (taichidem's first leapfrog step from rest reaches twice them)."""
    world, sim = _clump_rest(clump_sample, past_right_wall=1e-5)
    try:
        ex = lammps.write_lammps(tmp_path / "lmp", sim)
        # a disc centre lies past the right wall (placed there): the deck has taichidem's
        # half-plane walls (docs/exports.md), the walls where they are
        assert ex.walls == "halfplane" and np.all(ex.wall_shift == 0)
        assert any("beyond the right wall" in n for n in ex.notes)
        assert "fix walls all addforce" in ex.deck.read_text() and " wall/gran granular" not in ex.deck.read_text()
        desc = world.desc
        now = world.state()
        d = lammps.read_lammps_data(ex.data)
        rho = desc.materials[0].density
        np.testing.assert_array_equal(d["id"], np.arange(1, desc.disc_count + 1))
        np.testing.assert_array_equal(d["position"], now["disc_position"])
        np.testing.assert_array_equal(d["radius"], world.radius_np)
        np.testing.assert_allclose(d["mass"], rho * np.pi * world.radius_np ** 2, rtol=1e-14)
        np.testing.assert_array_equal(d["molecule"], desc.disc_body + 1)
        rows = np.array([line.split() for line in ex.bodies.read_text().splitlines()[2:]], float)
        assert rows.shape == (desc.body_count, 20) and ex.bodies_rigid == desc.body_count
        np.testing.assert_array_equal(rows[:, 1], desc.body_mass)
        np.testing.assert_array_equal(rows[:, 2:4], now["body_position"])
        np.testing.assert_array_equal(rows[:, 7], desc.body_inertia)                  # izz
        np.testing.assert_allclose(rows[:, 5] + rows[:, 6], desc.body_inertia, rtol=1e-12)  # planar
        v_half = rows[:, 11:13]
        sim.run(1)
        v1 = world.state()["body_velocity"]
        np.testing.assert_allclose(2 * v_half, v1, rtol=1e-10, atol=1e-12 * np.abs(v1).max())
        np.testing.assert_allclose(2 * rows[:, 16] / desc.body_inertia, world.state()["body_spin"],
                                   rtol=1e-10, atol=1e-12 * np.abs(world.state()["body_spin"]).max())
        deck = ex.deck.read_text()
        assert "pair_coeff 1 1 hooke 50000000.0 0.0 tangential linear_history 50000000.0 0.0 0.5" in deck
        assert "neigh_modify exclude molecule/intra clumps" in deck
        kn_lat = 1e8 * 3e7 / (1e8 + 3e7)
        assert f"variable force_left atom (v_overlap_left>0)*({kn_lat!r})*v_overlap_left" in deck
    finally:
        world.destroy()


def test_lammps_refuses_what_it_cannot_reproduce(disc_run, tmp_path):
    """PFC local damping and moving walls are named and refused unless dropped; a disc centre
    beyond a wall moves that wall out (or is refused)."""
    with pytest.raises(ValueError, match=r"PFC local damping.*alpha = 0\.7"):
        lammps.write_lammps(tmp_path / "a", disc_run.simulation)
    with pytest.raises(ValueError, match="not among the features"):
        lammps.write_lammps(tmp_path / "a", disc_run.simulation, drop=("gravity",))
    ex = lammps.write_lammps(tmp_path / "a", disc_run.simulation, drop=tuple(lammps.FEATURES))
    assert "local_damping" in ex.dropped and any("dropped: PFC local damping" in n for n in ex.notes)
    assert ex.shear_dropped > 0 and any("shear springs not exported" in n for n in ex.notes)
    assert "# note: dropped: PFC local damping" in ex.deck.read_text()
    kn_lat = 1e8 * 3e7 / (1e8 + 3e7)  # the disc material's kn in series with the lateral wall's
    assert ex.walls == "gran" and np.all(ex.wall_shift == 0)  # no centre beyond a wall
    assert f"wall/gran granular hooke {kn_lat!r} 0.0 tangential linear_nohistory" in ex.deck.read_text()
    # a disc whose centre lies 1 mm beyond the left wall
    b = td.WorldBuilder(materials=[td.Material(friction=0.5)], walls=td.box_walls(0.1, 0.1))
    b.add_disc(radius=0.004, position=(-0.001, 0.05))
    b.add_disc(radius=0.004, position=(0.05, 0.05))
    with td.Simulation(b.finalize(), max_overlap=2.0) as sim:  # a scene meant so
        with pytest.raises(ValueError, match=r"disc 0 .* beyond the left wall"):
            lammps.write_lammps(tmp_path / "b", sim, walls="gran", crossed="refuse")
        assert lammps.write_lammps(tmp_path / "b", sim).walls == "halfplane"
        ex = lammps.write_lammps(tmp_path / "b", sim, walls="gran")
    assert ex.wall_shift[0] == pytest.approx(0.001 + 0.25 * 0.004) and np.all(ex.wall_shift[1:] == 0)
    assert ex.wall_position[0] == pytest.approx(-0.002)
    assert f"xplane {float(ex.wall_position[0])!r} NULL" in ex.deck.read_text()


# ---- the export app --------------------------------------------------------------------------
def _app(*argv):
    import contextlib
    import io

    from taichidem.apps import export_lammps
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = export_lammps.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def run_folder(disc_run, tmp_path_factory):
    """A biaxial app's sample folder S-4 with the consolidated run's checkpoint and done.json."""
    from taichidem.studies.biaxial import RUN_FOLDER
    sdir = tmp_path_factory.mktemp("run") / "S-4"
    sdir.mkdir()
    disc_run.save_checkpoint(sdir / "checkpoint.npz", meta=dict(fingerprint="f0", sample_id="S-4"))
    (sdir / "done.json").write_text(json.dumps(dict(format=RUN_FOLDER.done_format, fingerprint="f0", id="S-4", rows=1)))
    return sdir


def test_export_app_bad_input(run_folder, tmp_path):
    """Each refusal is one line 'error: ...' naming the problem, exit code 2, nothing written."""
    out = tmp_path / "out"
    cases = []
    cases.append((tmp_path / "missing", "not a folder"))
    empty = tmp_path / "empty"
    empty.mkdir()
    cases.append((empty, "no checkpoint.npz"))
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "checkpoint.npz").write_bytes(b"not a zip")
    cases.append((broken, "not a readable taichidem checkpoint"))
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    shutil.copy(run_folder / "checkpoint.npz", unfinished / "checkpoint.npz")
    cases.append((unfinished, "not a finished run .*phase 'shear'"))
    other = tmp_path / "other"
    shutil.copytree(run_folder, other)
    (other / "done.json").write_text(json.dumps(dict(format="something else")))
    cases.append((other, "not a finished-sample record"))
    plain = tmp_path / "plain"
    plain.mkdir()
    b = td.WorldBuilder(walls=td.box_walls(0.1, 0.1))
    b.add_disc(radius=0.004, position=(0.05, 0.05))
    with td.Simulation(b.finalize()) as sim:
        sim.save(plain / "checkpoint.npz")
    cases.append((plain, "not of a biaxial run"))
    cases.append((run_folder, "not exported, LAMMPS cannot reproduce: PFC local damping .*alpha = 0.7.*"
                              "--drop-unsupported"))
    truncated = tmp_path / "truncated"
    shutil.copytree(run_folder, truncated)
    whole = (run_folder / "checkpoint.npz").read_bytes()
    (truncated / "checkpoint.npz").write_bytes(whole[: len(whole) // 2])
    cases.append((truncated, "checkpoint"))
    nan = tmp_path / "nan"
    shutil.copytree(run_folder, nan)
    with np.load(run_folder / "checkpoint.npz", allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    data["state_disc_position"] = data["state_disc_position"].copy()
    edited = tmp_path / "edited"
    shutil.copytree(run_folder, edited)
    np.savez(edited / "checkpoint.npz", **dict(data, json_meta=np.array(str(data["json_meta"]).replace(
        '"sample_id"', '"step_count": 1000000000000, "sample_id"'))))
    cases.append((edited, "checkpoint .* is damaged: its arrays do not match the digest"))
    data["state_disc_position"][3, 0] = np.nan
    data["digest"] = np.array(checkpoint.digest(data))   # a NaN written with a valid digest
    np.savez(nan / "checkpoint.npz", **data)
    cases.append((nan, "state_disc_position holds 1 non-finite value.*row 3"))
    import re
    for folder, message in cases:
        code, _stdout, stderr = _app(folder, "--out", out)
        assert code == 2, (folder, stderr)
        assert stderr.count("\n") == 1 and stderr.startswith("error: "), stderr
        assert re.search(message, stderr), (message, stderr)
        assert not out.exists()
    code, _, stderr = _app(run_folder, "--out", out, "--steps", "-1")
    assert code == 2 and "--steps -1" in stderr


def test_export_app_writes_the_deck(run_folder, tmp_path):
    code, stdout, stderr = _app(run_folder, "--out", tmp_path / "deck", "--drop-unsupported")
    assert code == 0, stderr
    assert "S-4: exported" in stdout and "dropped: PFC local damping" in stdout
    assert (tmp_path / "deck" / "in.deck").is_file() and (tmp_path / "deck" / "data.lmp").is_file()
    d = lammps.read_lammps_data(tmp_path / "deck" / "data.lmp")
    state = checkpoint.state_of(checkpoint.load(run_folder / "checkpoint.npz"))
    np.testing.assert_array_equal(d["position"], state["disc_position"])


# ---- the cross-check against LAMMPS ----------------------------------------------------------
@pytest.fixture(scope="module")
def lmp():
    exe = lammps.find_lammps(LMP_INSTALLS)
    if exe is None:
        env = os.environ.get("TAICHIDEM_LMP")
        where = (f"$TAICHIDEM_LMP={env} is not an executable" if env else
                 f"$TAICHIDEM_LMP unset, no lmp on PATH, none at {', '.join(LMP_INSTALLS)}")
        reason = (f"LAMMPS not found ({where}): the cross-check against LAMMPS is skipped; "
                  "pip install -e '.[lammps]' or set TAICHIDEM_LMP to run it")
        warnings.warn(reason, stacklevel=2)
        print(reason)
        pytest.skip(reason)
    return exe


def _run_lammps(exe, folder, steps, every, *, ranks=1):
    cmd = [exe, "-in", "in.deck", "-var", "steps", str(steps), "-var", "every", str(every),
           "-log", "log.lammps", "-screen", "none"]
    if ranks > 1:
        mpirun = Path(exe).with_name("mpirun")
        mpirun = str(mpirun) if mpirun.exists() else shutil.which("mpirun")
        if mpirun is None:
            pytest.skip("no mpirun beside lmp or on PATH")
        cmd = [mpirun, "-np", str(ranks)] + cmd
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=600)
    log = (Path(folder) / "log.lammps")
    assert r.returncode == 0, (r.stderr[-2000:], log.read_text()[-3000:] if log.exists() else "")
    return time.perf_counter() - t0


def _measure(sim):
    """Wall forces (4,), summed normal force, mean stress, sum |shear| of the state now."""
    s = sim.world.state()
    wc = sim.wall_contacts().box
    force = np.bincount(wc.wall, weights=wc.normal_force, minlength=4)
    c = sim.contacts(s)
    wp = s["wall_position"]
    p = 0.25 * ((force[2] + force[3]) / (wp[1] - wp[0]) + (force[0] + force[1]) / (wp[3] - wp[2]))
    return force, float(c.normal_force.sum()), p, float(np.abs(c.shear_force).sum())


def _cross_check(exe, world, sim, folder, steps, every, *, ranks=1, walls="auto"):
    """Both codes ``steps`` steps from the sim's state; per sample: (step, taichidem
    (F, C, p, S), LAMMPS (F, C, p)); and the wall-clock times."""
    ex = lammps.write_lammps(folder, sim, steps=steps, every=every, walls=walls)
    if np.any(ex.wall_shift > 0):  # a wall moved out past a crossed centre: taichidem takes it too
        sim.world.set_state(dict(wall_position=ex.wall_position))
    t_lmp = _run_lammps(exe, folder, steps, every, ranks=ranks)
    table = lammps.read_walls_table(Path(folder) / lammps.WALLS_TABLE)
    index = {int(k): i for i, k in enumerate(table["step"])}
    rows = []
    t0 = time.perf_counter()
    k = 0
    while True:
        i = index[k]
        rows.append((k, _measure(sim), (table["force"][i], table["contacts"][i], table["mean_stress"][i])))
        if k >= steps:
            break
        sim.run(every)
        k += every
    t_td = time.perf_counter() - t0
    return rows, t_lmp, t_td


def _lever_fraction(sim):
    """Force-weighted mean of overlap / (2 r) over the disc-disc contacts now."""
    c = sim.contacts()
    r = np.minimum(sim.world.radius_np[c.disc_i], sim.world.radius_np[c.disc_j])
    return float(np.sum(c.normal_force * c.overlap / (2 * r)) / np.sum(c.normal_force))


@pytest.mark.slow
@pytest.mark.parametrize("which", ["discs", "clumps"])
def test_cross_check_200_steps(lmp, disc_run, clump_sample, tmp_path, which):
    """200 steps from rest in both codes: friction off, the same positions to roundoff (discs)
    and to the quaternion update (clumps); friction on, wall forces and the summed contact
    force within (mean overlap / 2r) x the summed shear force. The clumps run on 2 MPI ranks."""
    make = (lambda **kw: _disc_rest(disc_run, **kw)) if which == "discs" else \
        (lambda **kw: _clump_rest(clump_sample, **kw))
    ranks = 2 if which == "clumps" else 1
    world, sim = make(friction=0.0)
    try:
        rows, _, _ = _cross_check(lmp, world, sim, tmp_path / "frictionless", 200, 20, ranks=ranks)
    finally:
        world.destroy()
    rel = max(max(np.abs(L[0] - T[0]).max() / np.abs(T[0]).max(), abs(L[1] - T[1]) / T[1])
              for _, T, L in rows)
    limit = 1e-11 if which == "discs" else 1e-6
    print(f"\n{which}, friction off, 200 steps: largest relative difference {rel:.2e} (limit {limit:g})")
    assert rel < limit
    world, sim = make()
    try:
        lever = _lever_fraction(sim)
        rows, t_lmp, t_td = _cross_check(lmp, world, sim, tmp_path / "friction", 200, 20, ranks=ranks)
    finally:
        world.destroy()
    assert rows[0][1][3] == 0 and rows[-1][1][3] > 0  # shear springs start empty, then carry load
    worst_f = worst_c = worst_ratio = 0.0
    for k, (F, C, _p, S), (LF, LC, _Lp) in rows:
        tol = lever * S + 1e-9 * np.abs(F).max()
        dF, dC = np.abs(LF - F).max(), abs(LC - C)
        worst_f, worst_c = max(worst_f, dF / np.abs(F).max()), max(worst_c, dC / C)
        worst_ratio = max(worst_ratio, max(dF, dC) / tol)
        assert dF <= tol and dC <= tol, (k, dF, dC, tol)
    print(f"{which}, friction on, 200 steps: wall forces within {worst_f:.2e}, summed contact force "
          f"within {worst_c:.2e} (relative); {worst_ratio:.2f} of the tolerance (mean overlap/2r = "
          f"{lever:.4f} x summed shear force); LAMMPS {t_lmp:.1f} s on {ranks} rank(s), "
          f"taichidem {t_td:.1f} s")


def _spin_gap(exe, disc_run, folder, mu_r):
    """RMS of LAMMPS's spins minus taichidem's after 200 steps from rest (friction 0.5,
    rolling friction ``mu_r``), taichidem's leapfrog spin taken at the step (the mean of its
    half steps), and the RMS spin; and the largest wall-force difference over the summed
    shear force."""
    world, sim = _disc_rest(disc_run, friction=0.5)
    try:
        if mu_r:
            desc = world.desc.with_options(materials=tuple(dataclasses.replace(m, rolling_friction=mu_r)
                                                           for m in world.desc.materials))
            st = world.state()
            world.destroy()
            world, sim = _rest(desc, st, disc_run.simulation.dt)
        lammps.write_lammps(folder, sim, steps=200, every=200)
        _run_lammps(exe, folder, 200, 200)
        sim.run(200)
        force, _, _, shear = _measure(sim)
        w0 = sim.bodies().spin
        sim.run(1)
        spin = 0.5 * (w0 + sim.bodies().spin)
    finally:
        world.destroy()
    fin = lammps.read_final_dump(Path(folder) / lammps.FINAL_DUMP)
    table = lammps.read_walls_table(Path(folder) / lammps.WALLS_TABLE)
    wall = np.abs(table["force"][-1] - force).max() / shear
    return float(np.sqrt(np.mean((fin["spin"] - spin) ** 2))), float(np.sqrt(np.mean(spin ** 2))), wall


@pytest.mark.slow
def test_cross_check_rolling_resistance(lmp, disc_run, tmp_path):
    """Rolling resistance (mu_r = 0.3) against pair granular's rolling sds, 200 steps from rest
    with friction 0.5: the spins agree with LAMMPS's no worse than the same run without rolling
    resistance does (the spin gap of that run is the friction law's: LAMMPS's lever arm is the
    full radius, and neither code's first shear and rolling increment is the other's), and the
    wall forces as closely. A rolling stiffness off by 2x in the deck gives a gap ~5x the
    run without (measured: 7.5 against 1.4 rad/s)."""
    plain, rms0, wall0 = _spin_gap(lmp, disc_run, tmp_path / "plain", 0.0)
    rolling, rms, wall = _spin_gap(lmp, disc_run, tmp_path / "rolling", 0.3)
    print(f"\nspin gap after 200 steps: {rolling:.3f} rad/s with rolling resistance (rms spin {rms:.3f}), "
          f"{plain:.3f} without (rms {rms0:.3f}); wall forces within {wall:.2e} and {wall0:.2e} x sum |Fs|")
    assert rolling <= plain
    assert wall <= max(2 * wall0, 1e-3)


@pytest.fixture(scope="module")
def packed_cells():
    """Periodic cells of 100 discs and of 100 hexagon clumps compressed by the servo to 1e5 Pa
    (taichidem.protocol.shear): (description, state dict, shear rate of I = 0.05) each."""
    from taichidem.protocol.shear import ShearSpec, shear_world
    out = {}
    for which, edges in (("discs", 0), ("clumps", 6)):
        spec = ShearSpec(count=100, inertial_number=0.05, diameter=0.01, edges=edges)
        desc, deq = shear_world(spec)
        with td.Simulation(desc) as sim:
            sim.run(20000)
            out[which] = (desc, sim.state_dict(),
                          spec.inertial_number * np.sqrt(spec.pressure / spec.density) / deq)
    return out


def _cell_from(packed, rate, friction=0.0):
    """A fresh undamped periodic simulation at the packed state (the mean flow of ``rate``
    added, shear springs empty, D = 0, constant volume)."""
    from taichidem.engine.simulation import Simulation
    desc, st, _ = packed
    f = st["cell"]
    (x0, y0), (L, H) = f[0:2], f[2:4]
    vel = st["body_velocity"].copy()
    vel[:, 0] += rate * (st["body_position"][:, 1] - (y0 + 0.5 * H))
    mats = tuple(dataclasses.replace(m, friction=friction, restitution=None) for m in desc.materials)
    d = dataclasses.replace(desc, materials=mats, body_position=st["body_position"], body_angle=st["body_angle"],
                            body_velocity=vel, body_spin=st["body_spin"],
                            cell=td.PeriodicCell(float(L), float(H), origin=(float(x0), float(y0)), shear_rate=rate),
                            walls=td.box_walls(float(L), float(H), x0=float(x0), y0=float(y0)))
    return Simulation(d, max_overlap=None)


def _cell_cross_check(exe, packed, rate, folder, steps=200, every=20, ranks=1):
    """Both codes ``steps`` steps: the largest difference of the contacts' stress (xx, yy, yx)
    over sigma_yy along the run, and the largest difference of the final disc positions [m]
    (minimum image)."""
    sim = _cell_from(packed, rate)
    try:
        lammps.write_lammps(folder, sim, steps=steps, every=every)
        _run_lammps(exe, folder, steps, every, ranks=ranks)
        table = lammps.read_cell_table(Path(folder) / lammps.CELL_TABLE)
        index = {int(k): i for i, k in enumerate(table["step"])}
        worst, k = 0.0, 0
        sim.run(1)   # the stress read after step k + 1 is that of the positions of step k
        while k <= steps:
            s, i = sim.cell().contact_stress, index[k]
            worst = max(worst, max(abs(table["sxx"][i] - s[0, 0]), abs(table["syy"][i] - s[1, 1]),
                                   abs(table["syx"][i] - s[1, 0])) / abs(s[1, 1]))
            if k + every <= steps:
                sim.run(every)
            k += every
    finally:
        sim.destroy()
    sim = _cell_from(packed, rate)
    try:
        sim.run(steps)
        c, p = sim.cell(), sim.discs().position
    finally:
        sim.destroy()
    d = lammps.read_final_dump(Path(folder) / lammps.FINAL_DUMP)["position"] - p
    ky = np.round(d[:, 1] / c.size[1])
    d[:, 1] -= ky * c.size[1]
    d[:, 0] -= ky * c.shift
    d[:, 0] -= c.size[0] * np.round(d[:, 0] / c.size[0])
    return worst, float(np.abs(d).max())


@pytest.mark.slow
def test_cross_check_periodic_cell(lmp, packed_cells, tmp_path):
    """A periodic cell (triclinic box, fix deform xy erate remap v) against LAMMPS, frictionless,
    200 steps: unsheared, discs and clumps (2 ranks) end at the same positions to roundoff
    (contacts across both boundaries), and the discs' contact stress agrees to 1e-11; sheared,
    LAMMPS's box tilt changes at the end of a step, so its forces see the images one step
    late: the stress difference is that lag's, proportional to the shear rate (half the rate,
    half the difference)."""
    for which, ranks in (("discs", 1), ("clumps", 2)):
        worst, moved = _cell_cross_check(lmp, packed_cells[which], 0.0, tmp_path / f"{which}0", ranks=ranks)
        print(f"\n{which}, periodic, unsheared: stress within {worst:.2e} of sigma_yy, final positions within "
              f"{moved:.2e} m")
        assert moved < 1e-12
        if which == "discs":   # LAMMPS's virial of rigid bodies is not the body-centre one
            assert worst < 1e-11
    rate = packed_cells["discs"][2]
    full, _ = _cell_cross_check(lmp, packed_cells["discs"], rate, tmp_path / "sheared")
    half, _ = _cell_cross_check(lmp, packed_cells["discs"], 0.5 * rate, tmp_path / "half")
    print(f"discs, sheared at {rate:.4g} /s (I = 0.05): stress within {full:.2e} of sigma_yy; at half the rate "
          f"{half:.2e} (ratio {full / half:.3f})")
    assert full / half == pytest.approx(2.0, rel=0.1)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["discs", "clumps"])
def test_cross_check_20000_steps(lmp, disc_run, clump_sample, tmp_path, which):
    """20,000 steps from rest: the mean stress averaged over the run (every 100 steps) agrees
    within 1 %."""
    world, sim = (_disc_rest(disc_run) if which == "discs" else _clump_rest(clump_sample))
    try:
        rows, t_lmp, t_td = _cross_check(lmp, world, sim, tmp_path / "long", 20000, 100)
    finally:
        world.destroy()
    p_td = np.array([T[2] for _, T, _ in rows[1:]])
    p_lmp = np.array([L[2] for _, _, L in rows[1:]])
    mean_rel = p_lmp.mean() / p_td.mean() - 1
    print(f"\n{which}, 20000 steps: mean stress over the run {p_td.mean():.1f} Pa (taichidem), "
          f"{p_lmp.mean():.1f} Pa (LAMMPS): {100 * mean_rel:+.3f} %; "
          f"at the end {100 * (p_lmp[-1] / p_td[-1] - 1):+.3f} %; "
          f"LAMMPS {t_lmp:.1f} s, taichidem {t_td:.1f} s")
    assert abs(mean_rel) < 0.01


@pytest.mark.slow
def test_lammps_reads_the_same_masses(lmp, clump_sample, tmp_path):
    """LAMMPS's read_data gives each disc taichidem's unit-thickness mass and position."""
    world, sim = _clump_rest(clump_sample)
    try:
        ex = lammps.write_lammps(tmp_path / "m", sim, steps=0)
        _run_lammps(lmp, ex.folder, 0, 1)
        fin = lammps.read_final_dump(ex.folder / lammps.FINAL_DUMP)
        np.testing.assert_allclose(fin["mass"], world.desc.materials[0].density * np.pi * world.radius_np ** 2,
                                   rtol=1e-14)
        np.testing.assert_allclose(fin["position"], world.state()["disc_position"], rtol=0, atol=1e-15)
        np.testing.assert_array_equal(fin["molecule"], world.desc.disc_body + 1)
    finally:
        world.destroy()


def test_writers_refuse_a_non_finite_state(disc_run, tmp_path):
    """A state with a NaN (a blown-up run, a damaged file) is not written: the VTK frame and the
    LAMMPS export refuse it with a ValueError naming the array and the row, and write nothing."""
    frame = vtk.vtk_frame(disc_run.simulation)
    frame["velocity"] = frame["velocity"].copy()
    frame["velocity"][2, 1] = np.inf
    with pytest.raises(ValueError, match=r"velocity holds 1 non-finite value.*row 2"):
        vtk.write_frame(tmp_path / "bad.vtu", frame)
    assert not list(tmp_path.glob("bad*"))
    from taichidem.scene.validate import check_finite_arrays
    with pytest.raises(ValueError, match=r"write_lammps: the state: disc_position .*row 0"):
        check_finite_arrays({"disc_position": np.array([[np.nan, 0.0]])}, "write_lammps: the state")
    check_finite_arrays({"disc_position": np.zeros((3, 2)), "body": np.arange(3)}, "fine")  # no error


def test_a_biaxial_run_is_not_taken_for_its_simulation(disc_run, tmp_path):
    """save_vtk, snapshot_of and write_lammps take a Simulation: a BiaxialRun given instead is
    refused with one ValueError that names its .simulation, and nothing is written."""
    for call in (lambda: vtk.save_vtk(tmp_path / "f.vtu", disc_run), lambda: td.snapshot_of(disc_run),
                 lambda: lammps.write_lammps(tmp_path / "l", disc_run)):
        with pytest.raises(ValueError, match=r"is not a Simulation \(a BiaxialRun's is"):
            call()
    assert not any(tmp_path.iterdir())
