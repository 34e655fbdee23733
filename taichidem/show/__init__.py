"""What a user looks at: snapshots, the rasteriser, legends, GIFs, frame capture, figures.

The names here are the ones the apps and users draw with; the modules behind them may move.
``td.show(sim)`` (``taichidem.show.window.show``, the live viewer) shares its name with this
package: the package is callable and calls it, so ``td.show`` works whichever of the two the
name resolves to.
"""
import sys as _sys
import types as _types

from taichidem.show.gif import GifWriter, frame_count_of, write_png
from taichidem.show.legend import font
from taichidem.show.raster import render_frame
from taichidem.show.snapshot import Snapshot, chain_pairs, snapshot_of

__all__ = [
           "GifWriter",
           "Snapshot",
           "chain_pairs",
           "font",
           "frame_count_of",
           "render_frame",
           "snapshot_of",
           "write_png",
]


class _CallablePackage(_types.ModuleType):
    def __call__(self, *args, **kwargs):
        from taichidem.show.window import show
        return show(*args, **kwargs)


_sys.modules[__name__].__class__ = _CallablePackage
