"""qswarm ground station: outer loop (guidance route + optimal APF), engine, launcher."""
