# PX4's default Gazebo quadrotor (gz_x500). Rotor order and spin as PX4's quad-x airframe:
# 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW (positions here in FLU).
name: x500
mass_kg: 2.0
inertia_kg_m2: [0.02167, 0.02167, 0.04]
rotor_positions_flu_m: [[0.174, -0.174], [-0.174, 0.174], [0.174, 0.174], [-0.174, -0.174]]
rotor_spin: [1, 1, -1, -1]
thrust_model: quadratic
thrust_coefficient_n_per_rad_s2: 8.54858e-06
propeller_diameter_m: 0.254
thrust_ct_polynomial: [0.12, 0.0, 0.0]  # unused by the quadratic model
yaw_torque_per_thrust_m: 0.016  # gz moment constant
max_rotor_speed_rad_s: 1000.0
motor_tau_up_s: 0.0125
motor_tau_down_s: 0.025
drag_coefficient: 1.0
drag_area_flu_m2: [0.02, 0.02, 0.05]  # estimate: the gz model has rotor drag only
air_density_kg_m3: 1.2
gravity_m_s2: 9.81
crash_speed_m_s: 3.0
physics_rate_hz: 100.0
rate_controller:
  p_per_s: [25.0, 25.0, 12.0]
  i_per_s2: [50.0, 50.0, 20.0]
  d: [0.1, 0.1, 0.0]
  integrator_limit_rad: 0.3
  max_rate_rad_s: [3.84, 3.84, 3.49]
