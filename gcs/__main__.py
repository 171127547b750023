"""``python -m gcs`` is ``qswarm``."""

import sys

from gcs.cli import main

sys.exit(main())
