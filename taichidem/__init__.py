"""taichidem: Taichi-accelerated 2D discrete element method for granular materials.

Importing the package starts nothing (it imports Taichi, without its banner): call
``taichidem.init(...)`` (or let an app do it) before building a world. Data flows scene -> build -> world -> step -> protocol -> record -> show.
"""
import os as _os

# Taichi prints a banner on stdout when it is imported and checks for a newer version online;
# apps and `--json` output keep stdout for their own results (set these to override).
_os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")
_os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

from taichidem.engine.runtime import init, runtime_info  # noqa: E402

__version__ = "0.1.0"
__all__ = ["init", "runtime_info", "__version__"]
