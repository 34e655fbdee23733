"""Image files: PNG frames, animated GIFs written one frame at a time, frame counts.

Owns: ``write_png``, ``GifWriter`` (its one palette per file and the frame-to-palette mapping)
and ``frame_count_of``. Everything here goes through Pillow: the PNG encoder, the palette
quantiser, and the GIF header, frame and LZW encoding (``PIL.GifImagePlugin.getheader`` and
``getdata``). Both files are written atomically (``taichidem.record.files``): under a temporary
name, put in place when complete, so a full disk or a kill never leaves a truncated image.
"""
import contextlib
import os

import numpy as np
from PIL import GifImagePlugin, Image

from taichidem.record.files import AtomicFile, atomic_write, naming
from taichidem.show.colours import BACKGROUND, OUTLINE, TEXT, WALL, chain_colour

__all__ = ["GifWriter", "frame_count_of", "write_png"]


def write_png(path, image: np.ndarray) -> None:
    """Write an RGB image, shape (H, W, 3), uint8, to ``path`` as PNG (lossless), atomically:
    on any failure ``path`` keeps what it had and no temporary file is left."""
    picture = Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8), "RGB")
    with atomic_write(path) as f, naming(path):
        picture.save(f, format="PNG")


def frame_count_of(path) -> int:
    """Number of frames in an image file (1 for a PNG)."""
    with Image.open(os.fspath(path)) as im:
        return int(getattr(im, "n_frames", 1))


class GifWriter:
    """Animated GIF written one frame at a time, looping forever; memory stays about one frame.

    with GifWriter("shear.gif", fps=10) as gif:
        for snapshot in snapshots:
            gif.append(render_frame(snapshot, view=view, force_scale=force_max))

    Without ``with``: the first ``append`` opens the file and ``close()`` finishes it. The file
    holds exactly the frames appended, repeated ones included (``frame_count`` counts them).
    It is written under a temporary name beside ``path`` and appears at ``path`` only when
    ``close()`` completes it: a writer left by an exception (a ``with`` block ended by an error
    other than KeyboardInterrupt, which keeps the frames so far), dropped unclosed, stopped by
    ``abort()``, or whose write failed (a full disk) leaves no file and no temporary file; a
    writer closed with no frame writes nothing.
    Every frame must have the same size (fix ``view`` and ``height`` in ``render_frame``); a frame
    of another size raises ValueError.
    Colours: one 256-entry palette for the whole file (the GIF's global colour table), so colours
    do not flicker between frames: ``reserved_colours`` (default: the force-chain ramp, walls,
    outlines, text, background) plus the most used colours of the first frame (median cut);
    frames map to it without dithering.
    fps: frames per second; GIF delays are whole hundredths of a second, so the delay is
    round(100 / fps) cs, at least 2 (browsers slow shorter delays down to 10 cs).

    Each frame is mapped to the palette and encoded (LZW) by Pillow as it is appended, then
    written and dropped: nothing is kept but the palette. Not ``Image.save(save_all=True,
    append_images=...)`` nor imageio's GIF writer (Pillow 13, imageio 2.38): they hold every
    frame until the file is closed and merge identical consecutive frames into one longer frame,
    ``optimize=False`` or not (6 appended with 2 repeats, 3 written), which would break a
    GIF's frame count (the batch app pads a run's last frame). So the file is put together
    from Pillow's own GIF pieces: ``GifImagePlugin.getheader`` (header, global colour table,
    loop extension) once, ``getdata`` (delay, image descriptor, LZW data) per frame.
    """

    def __init__(self, path, *, fps: float = 10.0, reserved_colours=None):
        if not fps > 0:
            raise ValueError(f"fps={fps!r} must be > 0")
        self.path = os.fspath(path)
        self.fps = float(fps)
        self.delay_cs = max(2, round(100.0 / self.fps))
        self.frame_count = 0
        self._reserved = (_default_reserved_colours() if reserved_colours is None
                          else np.asarray(reserved_colours, dtype=np.uint8).reshape(-1, 3))
        if len(self._reserved) > 255:
            raise ValueError("at most 255 reserved colours (a GIF palette has 256)")
        self._out = None
        self._file = None
        self._palette = None
        self._shape = None
        self._closed = False
        self._broken = False

    def __enter__(self):
        self._open()
        return self

    def _open(self):
        if self._closed:
            raise RuntimeError(f"GifWriter({self.path!r}) was closed; make a new one")
        if self._file is None:
            self._out = AtomicFile(self.path)
            self._file = self._out.file

    def _write(self, parts) -> None:
        try:
            with naming(self.path):
                self._file.writelines(parts)
        except BaseException:
            self._broken = True  # part of a frame may be in the file: it must not be published
            raise

    def append(self, image: np.ndarray) -> None:
        """Add one RGB frame, shape (H, W, 3), uint8 (the file is opened by the first frame
        when the writer is not used in a ``with`` block; then call ``close()``)."""
        self._open()
        image = np.ascontiguousarray(image, dtype=np.uint8)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"frame shape {image.shape}: expected (H, W, 3)")
        rgb = Image.fromarray(image, "RGB")
        first = self._palette is None
        if first:
            self._shape = image.shape
            self._palette = self._make_palette(rgb)
        elif image.shape != self._shape:
            raise ValueError(f"frame shape {image.shape} differs from the first {self._shape}")
        index = np.array(rgb.quantize(palette=self._palette, dither=Image.Dither.NONE))
        # Pillow's palette lookup is approximate (it searches coarse colour boxes), so a
        # reserved colour could come out as a near neighbour (white as 250 grey): map exact
        # matches of reserved colours to their own entries.
        key = (image[..., 0].astype(np.int32) << 16) | (image[..., 1].astype(np.int32) << 8) \
            | image[..., 2]
        if len(self._reserved_key):
            at = np.minimum(np.searchsorted(self._reserved_key, key), len(self._reserved_key) - 1)
            exact = self._reserved_key[at] == key
            index[exact] = self._reserved_entry[at[exact]]
        indexed = Image.fromarray(index.astype(np.uint8), "P")
        indexed.putpalette(self._palette.getpalette())
        if first:
            # Logical screen with the 256-entry global colour table (background = entry 0),
            # then the NETSCAPE2.0 extension with loop count 0 = forever.
            header, _ = GifImagePlugin.getheader(indexed, info={"loop": 0, "optimize": False})
            self._write([b"".join(header)])
        # Graphics control extension (delay, disposal 1: leave the frame in place, no
        # transparency) and the full-size frame, on the global colour table.
        parts = GifImagePlugin.getdata(indexed, duration=10 * self.delay_cs, disposal=1)
        self._write(parts)
        # The list belongs to a class getdata makes per call, freed only by the cyclic garbage
        # collector: emptied here, the encoded frame does not wait for it.
        parts.clear()
        self.frame_count += 1

    def _make_palette(self, rgb):
        free = 256 - len(self._reserved)
        adaptive = rgb.quantize(colors=free, method=Image.Quantize.MEDIANCUT)
        colours = np.asarray(adaptive.getpalette()[:3 * free], np.uint8).reshape(-1, 3)
        table = np.zeros((256, 3), np.uint8)
        table[:len(self._reserved)] = self._reserved
        table[len(self._reserved):len(self._reserved) + len(colours)] = colours
        palette = Image.new("P", (1, 1))
        palette.putpalette(table.reshape(-1).tolist())
        reserved = self._reserved.astype(np.int32)
        key = (reserved[:, 0] << 16) | (reserved[:, 1] << 8) | reserved[:, 2]
        order = np.argsort(key, kind="stable")
        self._reserved_key, self._reserved_entry = key[order], order.astype(np.uint8)
        return palette

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None or issubclass(exc_type, KeyboardInterrupt):
            self.close()
        else:
            self.abort()

    def close(self) -> None:
        """Finish the file (the GIF trailer) and put it at ``path``; a no-op when already
        closed. A writer whose write failed, or with no frame, writes nothing."""
        if self._closed:
            return
        self._closed = True
        out, self._out, self._file = self._out, None, None
        if out is None:
            return
        if self._broken or not self.frame_count:
            out.discard()
            return
        try:
            with naming(self.path):
                out.file.write(b";")
        except BaseException:
            out.discard()
            raise
        out.commit()

    def abort(self) -> None:
        """Drop the file being written: nothing appears at ``path``, no temporary file stays."""
        self._closed = True
        out, self._out, self._file = self._out, None, None
        if out is not None:
            out.discard()

    def __del__(self):
        with contextlib.suppress(Exception):
            self.abort()


def _default_reserved_colours() -> np.ndarray:
    ramp = chain_colour(np.linspace(0.0, 1.0, 48))
    fixed = np.array([BACKGROUND, WALL, OUTLINE, TEXT], np.float64)
    return np.round(np.concatenate([fixed, ramp])).astype(np.uint8)
