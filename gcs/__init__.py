"""qswarm ground station: outer loop (guidance route + optimal APF), engine, launcher."""

import common  # noqa: F401  (first: it points numba's kernel cache at a source-keyed folder)
