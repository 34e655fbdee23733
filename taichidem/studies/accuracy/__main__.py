import sys

from taichidem.studies.accuracy import _worker_main

sys.exit(_worker_main(sys.argv[1:]))
