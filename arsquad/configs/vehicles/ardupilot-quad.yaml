# ArduCopter's built-in SITL quad as `arducopter --model quad --defaults copter.parm` (ArduCopter
# 4.7-dev): ArduPilot libraries/SITL SIM_Frame.h (the default Model), SIM_Frame.cpp (init,
# calculate_forces), SIM_Motor.cpp (calc_thrust, yaw torque, momentum drag), with copter.parm's
# + frame (FRAME_CLASS 1, FRAME_TYPE 0) and the ATC_RAT_* gains the running binary reported
# (instance 11, PARAM_REQUEST_READ). Motor order and spin as SIM_Frame's quad_plus_motors (and
# ArduCopter's + frame): m1 right CCW, m2 left CCW, m3 front CW, m4 back CW; positions in FLU.
#
# Where arsquad's model differs from SIM_Multicopter's (stated, not hidden):
# - SITL thrust is 0.5 rho A (v_out^2 - v_in^2), v_out^2 proportional to (1 - e) c + e c^2 with
#   e = propExpo = MOT_THST_EXPO 0.65, which ArduCopter's linearisation inverts, so its throttle
#   (and SET_ATTITUDE_TARGET thrust with GUID_OPTIONS bit 3) is linear in thrust, as arsquad's
#   `ctbr` collective is. A `motors` command here is a rotor speed fraction (thrust ~ c^2).
#   The inflow term v_in (about 0.2% of hover thrust at 1 m/s climb) is left out.
# - Thrust-to-weight: the SITL sizes its motors so that hoverThrOut 0.39 of full thrust hovers;
#   through ArduCopter's battery compensation (MOT_BAT_VOLT_MAX 12.8 V, the simulated pack at
#   12.6 V sagging under load) the thrust command that hovers is lower: measured on the binary
#   with GUID_OPTIONS 8, hover at 0.375 and 2.72 g per unit thrust (steps of +-0.1 for 0.5 s),
#   so 4 T_max = weight / 0.375 here (MOT_THST_HOVER stays at copter.parm's 0.39 through a
#   30 s hover: the learning is slow).
# - SITL drag is linear momentum drag per motor (mdrag_coef 0.2: 0.71 N per m/s at hover thrust
#   on each axis) plus quadratic areaCd (0.10 N/(m/s)^2, from refSpd 15.08 m/s at refAngle 45
#   deg); arsquad has quadratic drag only: set to the SITL's total at 1 m/s (0.81 N), less below.
# - SITL motors have no lag, only a slew limit (slew_max 150 per s of command: full range in
#   6.7 ms), here a first-order lag of a few ms; SITL's rotational damping (refRotRate 120 deg/s:
#   0.058 rad/s^2 per rad/s) is left out.
name: ardupilot-quad
mass_kg: 3.0  # Model.mass
# SITL inertia when the model gives none: 50% of the mass on a ring of diagonal_size / 2 = 0.175 m
inertia_kg_m2: [0.02296875, 0.02296875, 0.0459375]
# SIM_Motor places each rotor at diagonal_size = 0.35 m from the centre (cos, sin of its angle)
rotor_positions_flu_m: [[0.0, -0.35], [0.0, 0.35], [0.35, 0.0], [-0.35, 0.0]]
rotor_spin: [1, 1, -1, -1]
thrust_model: quadratic
# per rotor T_max = 3 kg * 9.80665 / 4 / 0.375 = 19.613 N at a nominal 1000 rad/s
thrust_coefficient_n_per_rad_s2: 1.9613e-05
propeller_diameter_m: 0.35  # unused by the quadratic model
thrust_ct_polynomial: [0.12, 0.0, 0.0]  # unused by the quadratic model
# SIM_Motor's yaw torque 0.05 * diagonal_size * c * T: d(torque)/dT = 0.0175 (c + T dc/dT) =
# 0.016 m at hover (c = 0.55); the hover torques cancel, so the increment is what matters
yaw_torque_per_thrust_m: 0.016
max_rotor_speed_rad_s: 1000.0
motor_tau_up_s: 0.005
motor_tau_down_s: 0.005
drag_coefficient: 1.0
drag_area_flu_m2: [1.473, 1.473, 1.473]  # 0.5 * 1.1 * 1.0 * A = 0.81 N/(m/s)^2
air_density_kg_m3: 1.1  # SITL's ISA density at refAlt 593 m and refTempC 25 C
gravity_m_s2: 9.80665  # GRAVITY_MSS
crash_speed_m_s: 3.0
physics_rate_hz: 400.0  # ArduCopter's SCHED_LOOP_RATE: its rate controller runs at 400 Hz
# ArduCopter's rate PIDs (AC_AttitudeControl_Multi) output normalised roll/pitch/yaw, which the +
# mixer (AP_MotorsMatrix, factors normalised to +-0.5) turns into +-0.5 of one rotor's thrust on
# the two rotors of the axis (roll, pitch) or on all four (yaw), scaled by the battery
# compensation; with the thrust above that is per unit output
#   roll/pitch: 2 * 0.5 * T_max * 0.35 m / Ixx = 298.9 rad/s^2
#   yaw:        4 * 0.5 * T_max * 0.016 m / Izz = 13.66 rad/s^2
# and the gains below are ATC_RAT_{RLL,PIT,YAW}_{P,I,D} times these (ATC_RAT_YAW_P/I from
# copter.parm). ArduCopter low-passes the rate target (FLTT 20 Hz), the D term (FLTD 20 Hz), the
# yaw error (FLTE 2.5 Hz) and the gyro (INS_GYRO_FILTER 20 Hz), and shapes GUIDED body-rate
# input by its acceleration limits (ATC_ACCEL_R_MAX 1100 deg/s^2, ATC_ACCEL_Y_MAX 270 deg/s^2);
# arsquad's controller has neither. The slow yaw matters (a policy trained on the bare yaw gains
# drove ArduCopter into a growing yaw oscillation): the yaw D below (ATC_RAT_YAW_D is 0) stands
# for them, making the 1 rad/s yaw step reach half in 300 ms as the binary's did (301 ms; 168 ms
# with d 0). Measured roll steps: 50% in 56 ms, 63% in 66 ms, peak 1.04 (here 33, 48, 1.04).
rate_controller:
  p_per_s: [40.35, 40.35, 4.098]  # ATC_RAT_RLL_P = ATC_RAT_PIT_P 0.135, ATC_RAT_YAW_P 0.3
  i_per_s2: [40.35, 40.35, 0.2732]  # ATC_RAT_RLL_I = ATC_RAT_PIT_I 0.135, ATC_RAT_YAW_I 0.02
  d: [1.076, 1.076, 0.8]  # ATC_RAT_RLL_D = ATC_RAT_PIT_D 0.0036; yaw: see above
  integrator_limit_rad: 3.7  # ATC_RAT_RLL_IMAX 0.5 (normalised) / ATC_RAT_RLL_I 0.135
  max_rate_rad_s: [3.84, 3.84, 3.49]  # the action scale of the other presets
