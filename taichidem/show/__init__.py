"""What a user looks at: snapshots, the rasteriser, legends, GIFs, frame capture, figures.

The names here are the ones the apps and users draw with; the modules behind them may move.
"""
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
