# Case I (Table VI): one big obstacle on the route. Paper: total 0.2310, minimal 0.2122.
name: case1_big_obstacle
description: "Case I - big obstacle (Table VI)"
starts_m:            # Table V [m; ENU], on the ground
  - [1.0, 1.0, 0.0]    # Q1 leader
  - [50.0, 1.0, 0.0]   # Q2
  - [1.0, 50.0, 0.0]   # Q3
  - [25.0, 20.0, 0.0]  # Q4
  - [20.0, 25.0, 0.0]  # Q5
formation: v5
obstacles:           # x, y [m; ENU], height, radius [m]
  - {x_m: 200.0, y_m: 200.0, height_m: 50.0, radius_m: 20.0}
apf:
  strategy: total    # total | minimal | combined
mission:
  target_m: [500.0, 500.0, 30.0]
index:
  duration_s: 180.0  # the `fixed` window: the first 180 s, the same span for every strategy
