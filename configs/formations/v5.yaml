# The paper's V (eq. 21-24, Table IV) with l = 2, v = pi/4 and the constants 2 and 6 (the
# printed v = pi/2 gives a line, docs/outer-loop.md). Followers 1 and 2 (the paper's 2 and 3)
# follow the leader at (2 l sin v, -6 l cos v, 0) and (-6 l sin v, 2 l cos v, 0); 3 and 4
# repeat them from 1 and 2. Same as gcs.guidance.formation.v_formation().
rotate_with_course: false   # false = the paper's world-frame offsets
reference_course_deg: 45.0  # course the offsets are written for [deg, ENU from east]
course_hold_m: 5.0          # keep the previous course this close to the target [m]
vehicles:                   # index = vehicle (0 = leader); offset from the guide [m; ENU]
  - {guide: -1, offset_m: [0.0, 0.0, 0.0]}  # vehicle 0
  - {guide: 0, offset_m: [2.82842712474619, -8.485281374238571, 0.0]}  # vehicle 1
  - {guide: 0, offset_m: [-8.48528137423857, 2.8284271247461903, 0.0]}  # vehicle 2
  - {guide: 1, offset_m: [2.82842712474619, -8.485281374238571, 0.0]}  # vehicle 3
  - {guide: 2, offset_m: [-8.48528137423857, 2.8284271247461903, 0.0]}  # vehicle 4
