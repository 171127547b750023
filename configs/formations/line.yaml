# Line abreast of 5 across the paper's 45 degree route, 8 m apart (leader in the middle;
# each arm is a chain). Same as gcs.guidance.formation.line(5, 8.0).
rotate_with_course: false   # false = the paper's world-frame offsets
reference_course_deg: 45.0  # course the offsets are written for [deg, ENU from east]
course_hold_m: 5.0          # keep the previous course this close to the target [m]
vehicles:                   # index = vehicle (0 = leader); offset from the guide [m; ENU]
  - {guide: -1, offset_m: [0.0, 0.0, 0.0]}  # vehicle 0
  - {guide: 0, offset_m: [5.65685424949238, -5.656854249492381, 0.0]}  # vehicle 1
  - {guide: 0, offset_m: [-5.65685424949238, 5.656854249492381, 0.0]}  # vehicle 2
  - {guide: 1, offset_m: [5.65685424949238, -5.656854249492381, 0.0]}  # vehicle 3
  - {guide: 2, offset_m: [-5.65685424949238, 5.656854249492381, 0.0]}  # vehicle 4
