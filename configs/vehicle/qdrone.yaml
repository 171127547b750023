# Quanser Qdrone as flown by Sahal et al. (Table I, Table II). Units in the comments.
# Every key is checked on load: a misspelt or missing key is an error naming this file.
airframe:
  mass_kg: 1.0            # m [kg]
  gravity_mps2: 9.81      # g [m/s^2]
  jxx_kgm2: 0.03          # Jxx [kg m^2]
  jyy_kgm2: 0.03          # Jyy [kg m^2]
  jzz_kgm2: 0.04          # Jzz [kg m^2]
  arm_m: 0.2              # l, motor distance from the centre of mass [m]
  drag: 3.13e-5           # d, yaw torque factor (eq. 6) and vertical drag (eq. 7) [1/s]
  thrust_max_n: 1000.0    # U1 limit [N]; large, so the paper's scenarios never reach it
  half_height_m: 0.075    # half of the 15 cm frame [m] (height rule z - 0.075 <= h)
inner_loop:
  k1: 16.0                # altitude position gain [1/s^2]   (Table II)
  l1: 9.0                 # altitude velocity gain [1/s]     (Table II)
  k2: 100.0               # s7 (pitch) gain [1/s^2]          (Table II)
  l2: 21.0                # s7 (pitch) damping [1/s]         (Table II)
  k3: 100.0               # s8 (roll) gain [1/s^2]           (Table II)
  l3: 21.0                # s8 (roll) damping [1/s]          (Table II)
  k4: 0.09                # heading gain [1/s^2]             (Table II)
  l4: 0.61                # heading damping [1/s]            (Table II)
  tilt_ref_max: 0.5       # |s_ref| limit [-], 30 deg        (Table III)
  cruise_speed_mps: 5.0   # horizontal ground-speed limit [m/s] (designer's choice)
  cruise_gain: 0.1        # s reduction per m/s below the limit [s/m] (designer's choice)
  lateral_damping: 0.2    # tilt per m/s of velocity across the error direction [s/m] (designer's choice)
  cancel_gyroscopic: true # cancel the (J - J) q r terms exactly (designer's choice)
  fuzzy:
    close_m: 6.0          # close/middle boundary [m]        (Table III text)
    far_m: 25.0           # middle/far boundary [m]          (Table III text)
    close_overlap_m: 1.0  # half-width of the close/middle ramp [m] (designer's choice)
    far_overlap_m: 3.0    # half-width of the middle/far ramp [m] (designer's choice)
    fast_mps: 4.0         # slow/fast boundary [m/s]         (Table III text)
    speed_overlap_mps: 1.0  # half-width of the slow/fast ramp [m/s] (designer's choice)
    out_far: 0.5          # far -> 0.5                       (Table III)
    out_middle_fast: 0.3  # middle & fast -> 0.3             (Table III)
    out_middle_slow: 0.5  # middle & slow, missing in the paper (designer's choice)
    out_close_fast: -0.5  # close & fast -> -0.5 (brake)     (Table III)
    out_close_slow: 0.0   # close & slow -> 0                (Table III)
    close_slow_kp: 0.1    # close & slow first-order slope in distance [1/m] (designer's choice)
    close_slow_kd: 0.2    # close & slow first-order slope in speed [s/m] (designer's choice)
rates:
  physics_hz: 1000.0      # RK4 physics rate [Hz]
  control_hz: 500.0       # inner-loop rate [Hz], a divisor of physics_hz
rotors:                   # what a firmware face drives (docs/firmware-faces.md); designer's choices
  thrust_max_n: 5.0       # one rotor at full command [N]: thrust/weight 2.04, hover at 49 % thrust
  torque_max_nm: 0.08     # one rotor's yaw reaction at full command [N m]: 0.016 m per N of thrust
  speed_max_rad_s: 1100.0 # rotor speed at full command [rad/s] (10,500 rpm, 8-inch class)
  time_constant_s: 0.03   # motor speed lag [s] (small brushless motor with its propeller)
