# Case II (Table VII): one small obstacle. Table VII repeats r = 20 (a typo: the text says it is
# smaller than the formation); r = 1.5 as the discussion (docs/outer-loop.md). Paper: 0.2164 / 0.2033.
name: case2_small_obstacle
description: "Case II - small obstacle (Table VII, r = 1.5)"
starts_m:            # Table V [m; ENU], on the ground
  - [1.0, 1.0, 0.0]    # Q1 leader
  - [50.0, 1.0, 0.0]   # Q2
  - [1.0, 50.0, 0.0]   # Q3
  - [25.0, 20.0, 0.0]  # Q4
  - [20.0, 25.0, 0.0]  # Q5
formation: v5
obstacles:           # x, y [m; ENU], height, radius [m]
  - {x_m: 200.0, y_m: 200.0, height_m: 50.0, radius_m: 1.5}
apf:
  strategy: minimal  # total | minimal | combined
mission:
  target_m: [500.0, 500.0, 30.0]
index:
  duration_s: 180.0  # the `fixed` window: the first 180 s, the same span for every strategy
