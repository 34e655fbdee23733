"""taichidem: Taichi-accelerated 2D discrete element method for granular materials.

Importing the package starts nothing: call ``taichidem.init(...)`` (or let an app do it) before
building a world. Data flows scene -> build -> world -> step -> protocol -> record -> show.
"""
from .runtime import init, runtime_info

__version__ = "0.1.0"
__all__ = ["init", "runtime_info", "__version__"]
