"""``python -m taichidem.bench``: the benchmark entry point (the code is ``taichidem.studies.bench``),
run through the apps' wrapper (a bad value is one line and exit code 2)."""
import sys

from taichidem.apps.cli import app_main
from taichidem.studies.bench import main

if __name__ == "__main__":
    sys.exit(app_main(main))
