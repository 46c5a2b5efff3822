# PX4's SIH quadrotor as PX4 1.16 simulates it (airframe 10040 sihsim_quadx, SIH_VEHICLE_TYPE 0):
# PX4-Autopilot src/modules/simulation/simulator_sih/sih.cpp (the quadcopter branch of
# generate_force_and_torques, equations_of_motion) and sih_params.yaml (defaults); every SIH_*,
# MC_*RATE_* and CA_* figure below was read off the running 1.16 SITL binary too
# (PARAM_REQUEST_LIST, instance 11): they are the defaults, the airframe changes none of them.
# Rotor order and spin as CA_ROTOR0..3 of the airframe (PX4 quad-x): 0 front-right CCW,
# 1 rear-left CCW, 2 front-left CW (CA_ROTOR2_KM -0.05), 3 rear-right CW; positions here in FLU.
#
# Where arsquad's model differs from SIH's (state it, do not hide it):
# - SIH thrust is linear in the motor output u: T_i = SIH_T_MAX u_i, with the first-order lag
#   (SIH_T_TAU) on u. arsquad's rotor thrust is k w^2 with the lag on w. The `ctbr` mixer inverts
#   k w^2, so a collective thrust c gives 4 SIH_T_MAX c in both (PX4's allocation is linear too,
#   THR_MDL_FAC 0), and to first order about hover the thrust lag has the same time constant
#   (dT = 2 k w dw). A `motors` command here is a rotor speed fraction, in SIH a thrust fraction.
# - SIH drag is linear: -SIH_KDV v (1 N per m/s, world frame) and an angular damper -SIH_KDW w
#   (0.025 N m per rad/s). arsquad has quadratic body drag and no angular damper: the drag below
#   equals SIH's at 1 m/s (0.5 rho C_d A = 1 N/(m/s)^2), less below it (what a hover sees), so
#   the preset is slightly less damped than SIH; the missing angular damper is 1 rad/s^2 per
#   rad/s on roll/pitch against the rate P gain's 17 (6%), 0.8 against 2.7 on yaw.
# - SIH integrates with forward Euler at its loop rate (250 Hz here) and has no rotor speeds;
#   arsquad integrates RK4 at the same rate.
name: px4-sih
mass_kg: 1.0  # SIH_MASS
inertia_kg_m2: [0.025, 0.025, 0.03]  # SIH_IXX, SIH_IYY, SIH_IZZ (SIH_IXY/IXZ/IYZ 0)
# SIH_L_ROLL = SIH_L_PITCH = 0.2 m: each rotor 0.2 m from both body axes
rotor_positions_flu_m: [[0.2, -0.2], [-0.2, 0.2], [0.2, 0.2], [-0.2, -0.2]]
rotor_spin: [1, 1, -1, -1]
thrust_model: quadratic
# SIH_T_MAX 5 N per rotor at full output; SIH has no rotor speed, so w_max is a nominal
# 1000 rad/s and k = 5 N / w_max^2
thrust_coefficient_n_per_rad_s2: 5.0e-06
propeller_diameter_m: 0.2  # unused by the quadratic model
thrust_ct_polynomial: [0.12, 0.0, 0.0]  # unused by the quadratic model
yaw_torque_per_thrust_m: 0.02  # SIH_Q_MAX / SIH_T_MAX = 0.1 N m / 5 N, both linear in u
max_rotor_speed_rad_s: 1000.0
motor_tau_up_s: 0.05  # SIH_T_TAU, the same both ways
motor_tau_down_s: 0.05
drag_coefficient: 1.0
drag_area_flu_m2: [1.6667, 1.6667, 1.6667]  # 0.5 * 1.2 * 1.0 * A = SIH_KDV 1 N/(m/s) at 1 m/s
air_density_kg_m3: 1.2
gravity_m_s2: 9.808  # SIH: WGS84 normal gravity at SIH_LOC_LAT0 47.398 deg
crash_speed_m_s: 3.0
physics_rate_hz: 250.0  # SIH's loop (min of IMU_GYRO_RATEMAX 800, IMU_INTEG_RATE 250)
# PX4's rate PID (mc_rate_control) outputs normalised torque; the control allocator's
# normalised pseudo-inverse (ControlAllocationPseudoInverse) turns a roll or pitch torque of 1
# into motor outputs of +-1/sqrt(2) on each of the four X rotors, a yaw torque of 1 into +-1.
# Through SIH that is an angular acceleration per unit torque of
#   roll/pitch: 4 / sqrt(2) * SIH_L_ROLL * SIH_T_MAX / SIH_IXX = 113.14 rad/s^2
#   yaw:        4 * SIH_Q_MAX / SIH_IZZ                       = 13.33 rad/s^2
# and the gains below are MC_*RATE_K * MC_*RATE_{P,I,D} times these.
rate_controller:
  p_per_s: [16.971, 16.971, 2.6667]  # MC_ROLLRATE_P = MC_PITCHRATE_P 0.15, MC_YAWRATE_P 0.2
  i_per_s2: [22.627, 22.627, 1.3333]  # MC_ROLLRATE_I = MC_PITCHRATE_I 0.2, MC_YAWRATE_I 0.1
  d: [0.33941, 0.33941, 0.0]  # MC_ROLLRATE_D = MC_PITCHRATE_D 0.003, MC_YAWRATE_D 0
  # MC_RR_INT_LIM 0.3 (normalised torque) / MC_ROLLRATE_I 0.2; one limit for all axes here
  # (PX4's yaw limit, MC_YR_INT_LIM 0.3 / MC_YAWRATE_I 0.1, would be 3 rad)
  integrator_limit_rad: 1.5
  # the action scale: MC_ROLLRATE_MAX = MC_PITCHRATE_MAX 220 deg/s, MC_YAWRATE_MAX 200 deg/s
  max_rate_rad_s: [3.84, 3.84, 3.49]
