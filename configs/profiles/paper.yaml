# The paper's literal method (sections II.C-II.D, eq. 21-32): every designer's choice that
# changes the paper's field or its formation-keeping rules, and the setpoint envelope the paper
# does not have, set to what the paper writes.
# `--set profile=paper`; keys set by the scenario or by --set still win.
# docs/outer-loop.md lists each choice and what switching it off alone does.
apf:
  leader_turns_at_rho0: false   # eq. 26 as written for the leader too (no growth by rho0)
  goal_floor_m: 0.0             # ||X - X_target||^n unfloored in eq. 26-27
  minimal_floor_m: 0.0          # minimal rho0 = 2 r exactly
  escape_gain: 0.0              # no tangential escape: the field alone
keeping:
  slowdown_trigger: leader_distance  # "the distance between the leader and ... the followers"
  leader_speed_fraction: 0.0    # the leader's reference is X + F, no reference velocity
  follower_gain_per_s: 0.0      # no velocity feed-forward toward the guidance point
  follower_guide_velocity: false  # no reference velocity: the fuzzy rules on position alone
envelope:
  enabled: false                # no setpoint envelope: X + F_total goes out as the field gives it
