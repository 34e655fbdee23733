"""``python -m taichidem.view RUN_FOLDER``: play a run's saved frames in a window (the code is
``taichidem.apps.view``)."""
import sys

from taichidem.apps.view import main

if __name__ == "__main__":
    sys.exit(main())
