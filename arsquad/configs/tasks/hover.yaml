# The paper's hover task: start at (0, 0, 10) m and stay there; reward eq. (2) per control step.
name: hover
start_position_enu_m: [0.0, 0.0, 10.0]
start_euler_deg: [0.0, 0.0, 0.0]
target_position_enu_m: [0.0, 0.0, 10.0]
runtime_s: 5.0
control_rate_hz: 50.0
reward: l1
penalize_early_end: true
bounds_min_enu_m: [-150.0, -150.0, 0.0]
bounds_max_enu_m: [150.0, 150.0, 300.0]
randomize_init: false
hover_rms_error_m: 0.10
