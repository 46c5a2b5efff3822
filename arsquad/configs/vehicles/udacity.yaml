# The paper's vehicle: the Udacity RL-Quadcopter physics model (physics_sim.py), made a correct
# rigid body. Plus layout: rotors 0/1 on the body x axis (pitch), 2/3 on the y axis (roll).
name: udacity
mass_kg: 0.958
inertia_kg_m2: [0.025173, 0.025173, 0.041529]  # uniform box 0.51 x 0.51 x 0.235 m
rotor_positions_flu_m: [[0.4, 0.0], [-0.4, 0.0], [0.0, 0.4], [0.0, -0.4]]
rotor_spin: [1, 1, -1, -1]
thrust_model: advance_ratio
thrust_coefficient_n_per_rad_s2: 0.0  # unused by the advance-ratio model
propeller_diameter_m: 0.1
thrust_ct_polynomial: [0.12, -0.07, -0.1]  # C_T(J), Brandt & Selig low-Re propellers
# The original has no yaw torque; a propeller with C_P ~ 0.05 gives Q/T = C_P D / (2 pi C_T).
yaw_torque_per_thrust_m: 0.0066
max_rotor_speed_rad_s: 5654.867  # 900 rev/s
motor_tau_up_s: 0.0  # the original sets rotor speeds directly
motor_tau_down_s: 0.0
drag_coefficient: 0.3
drag_area_flu_m2: [0.11985, 0.11985, 0.2601]  # the box's faces
air_density_kg_m3: 1.2
gravity_m_s2: 9.81
crash_speed_m_s: 3.0
physics_rate_hz: 100.0
rate_controller:
  p_per_s: [20.0, 20.0, 10.0]
  i_per_s2: [40.0, 40.0, 20.0]
  d: [0.0, 0.0, 0.0]
  integrator_limit_rad: 0.3
  max_rate_rad_s: [3.84, 3.84, 3.49]  # PX4 MC_ACRO_R_MAX / P_MAX 220 deg/s, Y_MAX 200 deg/s
