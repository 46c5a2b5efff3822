# The paper's takeoff task: from (0, 0, 10) m to (0, 0, 150) m, Euler angles zero; reward TOR.
name: takeoff
start_position_enu_m: [0.0, 0.0, 10.0]
start_euler_deg: [0.0, 0.0, 0.0]
target_position_enu_m: [0.0, 0.0, 150.0]
runtime_s: 20.0
control_rate_hz: 50.0
penalize_early_end: true
takeoff:
  closing_reward: 1.0
  opening_penalty: 1.0
  deadband_m: 0.02
  crossing_bonus: 100.0
  distance_weight: 0.01
bounds_min_enu_m: [-150.0, -150.0, 0.0]
bounds_max_enu_m: [150.0, 150.0, 300.0]
randomize_init: false
# Randomised takeoff starts are milder in attitude than hover's: climbing near full thrust, a
# linear motor-level policy has little authority left to correct a tilt (even an LQR-tuned one
# loses most vehicles started at 10 degrees).
init_randomization:
  position_m: 0.5
  velocity_m_s: 0.5
  roll_pitch_deg: 3.0
  yaw_deg: 30.0
  body_rates_rad_s: 0.1
takeoff_final_error_m: 1.0
takeoff_window_error_m: 2.0
takeoff_window_s: 2.0
