# Wedge of 7 trailing the leader on the paper's 45 degree route: arms at 60 deg from the
# backward track, 8 m between a vehicle and its guide. Same as
# gcs.guidance.formation.wedge(7, 8.0, math.radians(60.0)).
rotate_with_course: false   # false = the paper's world-frame offsets
reference_course_deg: 45.0  # course the offsets are written for [deg, ENU from east]
course_hold_m: 5.0          # keep the previous course this close to the target [m]
vehicles:                   # index = vehicle (0 = leader); offset from the guide [m; ENU]
  - {guide: -1, offset_m: [0.0, 0.0, 0.0]}  # vehicle 0
  - {guide: 0, offset_m: [2.070552360820165, -7.727406610312547, 0.0]}  # vehicle 1
  - {guide: 0, offset_m: [-7.7274066103125465, 2.0705523608201664, 0.0]}  # vehicle 2
  - {guide: 1, offset_m: [2.070552360820165, -7.727406610312547, 0.0]}  # vehicle 3
  - {guide: 2, offset_m: [-7.7274066103125465, 2.0705523608201664, 0.0]}  # vehicle 4
  - {guide: 3, offset_m: [2.070552360820165, -7.727406610312547, 0.0]}  # vehicle 5
  - {guide: 4, offset_m: [-7.7274066103125465, 2.0705523608201664, 0.0]}  # vehicle 6
