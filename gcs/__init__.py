"""qswarm ground station: outer loop (guidance route + optimal APF), engine, launcher."""

import sitl  # noqa: F401  (first: it points numba's kernel cache at a source-keyed folder)
