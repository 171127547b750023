# Case III (Table VIII): four obstacles of radius 10, heights 5-50 m. Paper: 0.23 / 0.23.
name: case3_various_obstacles
description: "Case III - various obstacles (Table VIII)"
starts_m:            # Table V [m; ENU], on the ground
  - [1.0, 1.0, 0.0]    # Q1 leader
  - [50.0, 1.0, 0.0]   # Q2
  - [1.0, 50.0, 0.0]   # Q3
  - [25.0, 20.0, 0.0]  # Q4
  - [20.0, 25.0, 0.0]  # Q5
formation: v5
obstacles:           # x, y [m; ENU], height, radius [m]
  - {x_m: 200.0, y_m: 200.0, height_m: 50.0, radius_m: 10.0}
  - {x_m: 300.0, y_m: 275.0, height_m: 50.0, radius_m: 10.0}
  - {x_m: 220.0, y_m: 270.0, height_m: 5.0, radius_m: 10.0}
  - {x_m: 240.0, y_m: 250.0, height_m: 30.0, radius_m: 10.0}
apf:
  strategy: total    # total | minimal | combined
mission:
  target_m: [500.0, 500.0, 30.0]
index:
  duration_s: 180.0  # the `fixed` window: the first 180 s, the same span for every strategy
