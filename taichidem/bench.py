"""``python -m taichidem.bench``: the benchmark entry point (the code is ``taichidem.studies.bench``)."""
import sys

from taichidem.studies.bench import main

if __name__ == "__main__":
    sys.exit(main())
