"""What a user looks at: snapshots, the rasteriser, legends, GIFs, frame capture, figures.

The names here are the ones the apps and users draw with; the modules behind them may move.
"""
from taichidem.show.render import GifWriter, Snapshot, font, frame_count_of, render_frame, write_png
from taichidem.show.snapshot import chain_pairs, snapshot_of

__all__ = ["GifWriter", "Snapshot", "font", "frame_count_of", "render_frame", "write_png",
           "chain_pairs", "snapshot_of"]
