"""``python -m sitl ...``: the same as ``qswarm sitl ...``."""

import sys

from sitl.app import main

sys.exit(main())
