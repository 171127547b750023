# Case IV (Table IX): obstacles of radius 1.5 to 15, flown with the combined strategy.
name: case4_combined
description: "Case IV - combined strategy (Table IX)"
starts_m:            # Table V [m; ENU], on the ground
  - [1.0, 1.0, 0.0]    # Q1 leader
  - [50.0, 1.0, 0.0]   # Q2
  - [1.0, 50.0, 0.0]   # Q3
  - [25.0, 20.0, 0.0]  # Q4
  - [20.0, 25.0, 0.0]  # Q5
formation: v5
obstacles:           # x, y [m; ENU], height, radius [m]
  - {x_m: 200.0, y_m: 200.0, height_m: 50.0, radius_m: 15.0}
  - {x_m: 300.0, y_m: 325.0, height_m: 50.0, radius_m: 1.5}
  - {x_m: 220.0, y_m: 270.0, height_m: 5.0, radius_m: 10.0}
  - {x_m: 240.0, y_m: 250.0, height_m: 30.0, radius_m: 10.0}
apf:
  strategy: combined # total | minimal | combined
mission:
  target_m: [500.0, 500.0, 30.0]
index:
  duration_s: 180.0  # the `fixed` window: the first 180 s, the same span for every strategy
