# Crazyflie 2.x as in gym-pybullet-drones (cf2x). X layout, rotor order and spin as PX4's quad-x.
name: crazyflie
mass_kg: 0.027
inertia_kg_m2: [1.4e-05, 1.4e-05, 2.17e-05]
rotor_positions_flu_m: [[0.028072, -0.028072], [-0.028072, 0.028072], [0.028072, 0.028072], [-0.028072, -0.028072]]  # arm 0.0397 m at 45 deg
rotor_spin: [1, 1, -1, -1]
thrust_model: quadratic
thrust_coefficient_n_per_rad_s2: 2.8815e-08  # kf 3.16e-10 N/RPM^2
propeller_diameter_m: 0.046
thrust_ct_polynomial: [0.12, 0.0, 0.0]  # unused by the quadratic model
yaw_torque_per_thrust_m: 0.025127  # km / kf = 7.94e-12 / 3.16e-10
max_rotor_speed_rad_s: 2272.65  # 21,702 RPM
motor_tau_up_s: 0.015  # estimate for 7 mm brushed motors; not in the source
motor_tau_down_s: 0.03
drag_coefficient: 1.0
drag_area_flu_m2: [0.0006, 0.0006, 0.0025]  # estimate
air_density_kg_m3: 1.2
gravity_m_s2: 9.81
crash_speed_m_s: 3.0
physics_rate_hz: 200.0
rate_controller:
  p_per_s: [25.0, 25.0, 12.0]
  i_per_s2: [50.0, 50.0, 20.0]
  d: [0.1, 0.1, 0.0]
  integrator_limit_rad: 0.3
  max_rate_rad_s: [3.84, 3.84, 3.49]
