"""Off-screen frames and GIFs (taichidem.show), headless on the CPU backend."""
import math
import os

import numpy as np
import pytest

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

from _snapshots import synthetic_snapshot

import taichidem
import taichidem.engine.runtime
from taichidem.show.colours import chain_colour, chain_width
from taichidem.show.gif import GifWriter, frame_count_of, write_png
from taichidem.show.layout import default_view, frame_layout_of
from taichidem.show.raster import render_frame
from taichidem.show.snapshot import Snapshot

HEIGHT = 800
RADIUS = 0.04  # [m]
# Two touching discs, the line of centres tilted 30 deg so the chain is not pixel-aligned.
CENTRE_A = np.array([0.10, 0.15])
CENTRE_B = CENTRE_A + 2 * RADIUS * np.array([math.cos(math.radians(30)),
                                             math.sin(math.radians(30))])


@pytest.fixture(scope="module", autouse=True)
def taichi_cpu():
    # conftest.py starts Taichi for the session; ensure_init keeps that (init may run once).
    return taichidem.engine.runtime.ensure_init(arch="cpu")


def disc_snapshot(centres, pairs=(), forces=(), *, radius=RADIUS, walls=(0.0, 0.3, 0.0, 0.4)):
    """Disc bodies (one disc each) at ``centres`` [m] with contacts ``pairs`` and ``forces`` [N]."""
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    n = len(centres)
    return Snapshot(
        disc_position=centres, disc_radius=np.full(n, radius), disc_body=np.arange(n),
        body_position=centres, body_edges=np.zeros(n, int), body_outline=(None,) * n,
        walls=walls, contact_body=np.asarray(pairs, dtype=int).reshape(-1, 2),
        contact_force=np.asarray(forces, dtype=np.float64).reshape(-1), caption="two discs")


def pixel_centres(image):
    rows, cols = np.mgrid[0:image.shape[0], 0:image.shape[1]]
    return np.stack([cols + 0.5, rows + 0.5], axis=-1)


def distance_to_segment(points, a, b):
    """Distance [px] from points (..., 2) to the segment a-b (pixel coordinates)."""
    e = b - a
    s = np.clip(((points - a) @ e) / (e @ e), 0.0, 1.0)
    return np.linalg.norm(points - a - s[..., None] * e, axis=-1)


def chain_coverage(image, base, colour):
    """Per-pixel fraction of a pixel covered by a chain of ``colour``, from the frame ``image``
    and the same frame drawn without chains (``base``)."""
    d_image = image.astype(np.float64) - base
    d_line = np.asarray(colour, np.float64) - base
    return np.clip((d_image * d_line).sum(-1) / np.maximum((d_line ** 2).sum(-1), 1.0), 0, 1)


def test_chain_pixels_lie_on_segment_between_centres():
    """Chain-coloured pixels lie within w/2 + 0.75 px of the centre-to-centre segment; fill it."""
    # 0.75 px: a pixel is fully coloured once its 2 x 2 samples (0.35 px from its centre) are
    # covered. The segment comes from the frame's own world-to-pixel transform.
    force = 1.0e3
    snapshot = disc_snapshot([CENTRE_A, CENTRE_B], [[0, 1]], [force])
    image = render_frame(snapshot, height=HEIGHT, force_scale=force)
    layout = frame_layout_of(snapshot, height=HEIGHT)
    a, b = layout.world_to_pixel(np.array([CENTRE_A, CENTRE_B]))
    colour = chain_colour(1.0)
    chain = np.abs(image[:, :layout.legend_left].astype(int) - colour).max(axis=-1) <= 3
    distance = distance_to_segment(pixel_centres(image)[:, :layout.legend_left], a, b)
    half_width = 0.5 * float(chain_width(1.0, height=HEIGHT))
    assert chain.sum() > 0
    assert distance[chain].max() <= half_width + 0.75
    # Nearly every pixel well inside the capsule has the chain colour.
    core = distance <= half_width - 0.75
    assert chain[core].mean() > 0.98


def test_chain_width_grows_with_force():
    """Chains of F and 4F (force_scale 4F) are chain_width wide (+-0.75 px); 4F is wider."""
    # Width = chain coverage summed over a 12 px stretch at the segment's middle / 12 px;
    # 2 x 2 supersampling resolves a width to 0.5 px.
    force = 250.0
    base = render_frame(disc_snapshot([CENTRE_A, CENTRE_B]), height=HEIGHT,
                               chains=False).astype(np.float64)
    layout = frame_layout_of(disc_snapshot([CENTRE_A, CENTRE_B]), height=HEIGHT)
    a, b = layout.world_to_pixel(np.array([CENTRE_A, CENTRE_B]))
    axis = (b - a) / np.linalg.norm(b - a)
    along = (pixel_centres(base) - 0.5 * (a + b)) @ axis
    stretch = 12.0  # [px]
    near = (np.abs(along) <= 0.5 * stretch) & (
        distance_to_segment(pixel_centres(base), a, b) <= 10.0)
    widths = {}
    for factor in (1.0, 4.0):
        snapshot = disc_snapshot([CENTRE_A, CENTRE_B], [[0, 1]], [factor * force])
        image = render_frame(snapshot, height=HEIGHT, force_scale=4 * force)
        colour = chain_colour(factor / 4)
        widths[factor] = chain_coverage(image, base, colour)[near].sum() / stretch
        expected = float(chain_width(factor / 4, height=HEIGHT))
        assert widths[factor] == pytest.approx(expected, abs=0.75)
    assert widths[4.0] > widths[1.0] + 3.0


def test_weak_contacts_below_mean_are_hidden():
    """Rule "mean": of pairs at 1 and 9 kN only the 9 kN chain is drawn (exact pixel comparison)."""
    centres = [CENTRE_A, CENTRE_B, CENTRE_A + [0.0, 0.15], CENTRE_B + [0.0, 0.15]]
    snapshot = disc_snapshot(centres, [[0, 1], [2, 3]], [1.0e3, 9.0e3])
    image = render_frame(snapshot, height=HEIGHT).astype(int)
    base = render_frame(disc_snapshot(centres), height=HEIGHT, chains=False).astype(int)
    layout = frame_layout_of(snapshot, height=HEIGHT)
    ends = layout.world_to_pixel(np.array(centres))
    plot = slice(0, layout.legend_left)
    changed = np.abs(image - base).max(axis=-1)[:, plot] > 0
    near_weak = distance_to_segment(pixel_centres(image)[:, plot], ends[0], ends[1]) <= 6
    near_strong = distance_to_segment(pixel_centres(image)[:, plot], ends[2], ends[3]) <= 6
    assert not changed[near_weak].any()
    assert changed[near_strong].sum() > 100


def test_no_contacts_draw_no_chain_pixels():
    """No contacts: plot area equals the chains=False frame; no pixel within 8/255 of chains."""
    snapshot = synthetic_snapshot(40, 6, seed=2, contacts_per_body=0.0)
    assert snapshot.contact_count == 0
    image = render_frame(snapshot, height=HEIGHT)
    plain = render_frame(snapshot, height=HEIGHT, chains=False)
    plot = slice(0, frame_layout_of(snapshot, height=HEIGHT).legend_left)
    assert np.array_equal(image[:, plot], plain[:, plot])
    ramp = np.round(chain_colour(np.linspace(0, 1, 64))).astype(int)
    pixels = np.unique(image[:, plot].reshape(-1, 3), axis=0).astype(int)
    closest = np.abs(pixels[:, None, :] - ramp[None, :, :]).max(axis=-1).min(axis=1)
    assert closest.min() > 8


@pytest.mark.parametrize("mode", ["outline", "discs"])
def test_frame_size_and_content(mode):
    """Size: height x width by aspect (+-1 px); >= 20 colours; body/disc centres not white."""
    snapshot = synthetic_snapshot(60, 6, seed=3)
    image = render_frame(snapshot, height=HEIGHT, mode=mode)
    layout = frame_layout_of(snapshot, height=HEIGHT)
    assert image.shape == (HEIGHT, layout.width, 3) and image.dtype == np.uint8
    x0, x1, y0, y1 = layout.view
    plot_height = layout.height - layout.plot_top - layout.plot_left  # bottom margin = left
    assert layout.scale * (x1 - x0) == pytest.approx(plot_height * (x1 - x0) / (y1 - y0), abs=1)
    assert layout.legend_left <= layout.width - 100
    assert len(np.unique(image.reshape(-1, 3), axis=0)) >= 20
    points = snapshot.body_position if mode == "outline" else snapshot.disc_position
    col, row = np.floor(layout.world_to_pixel(points)).astype(int).T
    assert (image[row, col] != 255).any(axis=-1).all()


def test_walls_are_drawn_at_the_box_faces():
    """Wall bands end at the inner faces given by the transform (+-1 px) on all four sides."""
    snapshot = disc_snapshot([[0.15, 0.2]], walls=(0.0, 0.3, 0.0, 0.4))
    image = render_frame(snapshot, height=HEIGHT).astype(int)
    layout = frame_layout_of(snapshot, height=HEIGHT)
    (left, top), (right, bottom) = layout.world_to_pixel(np.array([[0.0, 0.4], [0.3, 0.0]]))
    wall = (np.abs(image - (40, 40, 48)).max(axis=-1) <= 2)
    mid_row, mid_col = int((top + bottom) / 2), int((left + right) / 2)
    wall_cols = np.flatnonzero(wall[mid_row, :layout.legend_left])
    wall_rows = np.flatnonzero(wall[:, mid_col])
    inner_cols = wall_cols[np.flatnonzero(np.diff(wall_cols) > 1)[0]:][:2]
    inner_rows = wall_rows[np.flatnonzero(np.diff(wall_rows) > 1)[0]:][:2]
    assert inner_cols[0] + 1 == pytest.approx(left, abs=1)
    assert inner_cols[1] == pytest.approx(right, abs=1)
    assert inner_rows[0] + 1 == pytest.approx(top, abs=1)
    assert inner_rows[1] == pytest.approx(bottom, abs=1)


def test_frames_do_not_leak_into_each_other():
    """Frame A, frame B, frame A again: the two A images are identical (shared buffer cleared)."""
    first = synthetic_snapshot(30, 4, seed=4)
    other = synthetic_snapshot(30, 8, seed=5)
    image = render_frame(first, height=HEIGHT)
    render_frame(other, height=HEIGHT, mode="discs")
    assert np.array_equal(render_frame(first, height=HEIGHT), image)


def test_png_round_trip(tmp_path):
    """write_png stores the image losslessly (exact) and reads back as one frame."""
    import imageio.v2 as imageio
    image = render_frame(synthetic_snapshot(20, 4, seed=6), height=200)
    path = tmp_path / "frame.png"
    write_png(path, image)
    assert np.array_equal(imageio.imread(path)[..., :3], image)
    assert frame_count_of(path) == 1


def test_gif_has_every_frame_and_loops(tmp_path):
    """5 frames (2 identical) -> GIF of 5 frames, loop 0, 200 ms each, mean error < 8/255."""
    from PIL import Image
    snapshot = synthetic_snapshot(30, 6, seed=7)
    view = default_view(snapshot.walls)
    frames = [render_frame(snapshot, height=200, view=view,
                                  force_scale=float(snapshot.contact_force.max()) * k)
              for k in (1.0, 1.0, 1.5, 2.0, 3.0)]
    path = tmp_path / "anim.gif"
    with GifWriter(path, fps=5) as gif:
        for frame in frames:
            gif.append(frame)
    assert frame_count_of(path) == 5
    with Image.open(path) as im:
        assert im.info.get("loop") == 0
        assert im.info.get("duration") == 200
        im.seek(3)
        back = np.asarray(im.convert("RGB")).astype(int)
    assert np.abs(back - frames[3]).mean() < 8


def test_gif_writer_without_with_block(tmp_path):
    """GifWriter works without a ``with`` block: frames appended, close() finishes the file,
    Pillow reads back every frame; appending after close() raises RuntimeError."""
    from PIL import Image

    gif = GifWriter(tmp_path / "plain.gif", fps=10)
    for k in range(3):
        frame = np.full((20, 30, 3), 40 * k, np.uint8)
        gif.append(frame)
    gif.close()
    with Image.open(tmp_path / "plain.gif") as im:
        assert im.n_frames == 3 and im.size == (30, 20)
    with pytest.raises(RuntimeError, match="closed"):
        gif.append(np.zeros((20, 30, 3), np.uint8))


SEGMENT = np.array([[0.05, 0.30], [0.25, 0.36]])  # a segment wall away from the discs [m]
WALL_RGB = (40, 40, 48)


def test_segment_walls_are_drawn_along_the_segment():
    """A segment wall is a dark line of the box walls' width (4 px at 800 px): wall-coloured
    pixels inside the box lie within w/2 + 0.75 px of the segment, nearly every pixel within
    w/2 - 0.75 px of it is wall-coloured; without the segment no pixel near it is."""
    import dataclasses
    plain = disc_snapshot([CENTRE_A])
    snapshot = dataclasses.replace(plain, segments=SEGMENT[None])
    assert snapshot.segment_count == 1
    image = render_frame(snapshot, height=HEIGHT).astype(int)
    layout = frame_layout_of(snapshot, height=HEIGHT)
    a, b = layout.world_to_pixel(SEGMENT)
    (left, top), (right, bottom) = layout.world_to_pixel(np.array([[0.0, 0.4], [0.3, 0.0]]))
    centres = pixel_centres(image)
    inside = ((centres[..., 0] > left + 1) & (centres[..., 0] < right - 1)
              & (centres[..., 1] > top + 1) & (centres[..., 1] < bottom - 1))
    wall = (np.abs(image - WALL_RGB).max(axis=-1) <= 3) & inside
    distance = distance_to_segment(centres, a, b)
    half_width = 2.0
    assert wall.sum() > 0.6 * np.linalg.norm(b - a) * 2 * half_width  # fully dark pixels
    assert distance[wall].max() <= half_width + 0.75
    assert wall[(distance <= half_width - 0.75) & inside].mean() > 0.98
    without = render_frame(plain, height=HEIGHT).astype(int)
    dark = np.abs(without - WALL_RGB).max(axis=-1) <= 3
    assert not dark[inside & (distance <= half_width)].any()


def test_segment_contact_chain_runs_from_the_centroid_to_the_contact_point():
    """A chain to a segment wall: chain-coloured pixels lie within w/2 + 0.75 px of the line from
    the body's centroid to the contact point, and it is drawn over the wall line."""
    import dataclasses
    point = np.array([0.15, 0.325])   # on SEGMENT (y = 0.30 + 0.3 (x - 0.05))
    centre = np.array([0.15, 0.22])
    snapshot = dataclasses.replace(
        disc_snapshot([centre], radius=0.03), segments=SEGMENT[None],
        segment_contact_body=np.array([0]), segment_contact_point=point[None],
        segment_contact_force=np.array([500.0]))
    assert snapshot.max_chain_force == 500.0
    image = render_frame(snapshot, height=HEIGHT).astype(int)
    layout = frame_layout_of(snapshot, height=HEIGHT)
    a, b = layout.world_to_pixel(np.array([centre, point]))
    chain = np.abs(image[:, :layout.legend_left] - chain_colour(1.0)).max(axis=-1) <= 3
    distance = distance_to_segment(pixel_centres(image)[:, :layout.legend_left], a, b)
    half_width = 0.5 * float(chain_width(1.0, height=HEIGHT))
    assert chain.sum() > 0
    assert distance[chain].max() <= half_width + 0.75
    assert chain[distance <= half_width - 0.75].mean() > 0.98   # also where it crosses the wall
