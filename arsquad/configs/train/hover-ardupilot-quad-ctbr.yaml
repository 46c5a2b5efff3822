# Hover on ArduCopter's built-in SITL quad (--model quad, copter.parm) through collective thrust
# and body rates: flies ArduCopter GUIDED with SET_ATTITUDE_TARGET (thrust as thrust).
name: hover-ardupilot-quad-ctbr
task: hover
vehicle: ardupilot-quad
control: ctbr
randomize_init: true
# the real loop's latency (telemetry age, autopilot tick, link, and ArduCopter's rate input
# shaping: ~30 ms before a roll step shows), randomised per episode (up to 60 ms: 0.28-0.33 m
# RMS on the binary, its yaw swinging by +-20 deg; up to 80 ms: 0.06-0.07 m), and
# the heading the autopilot hands over: ArduCopter SITL keeps its home heading (353 deg), ENU yaw
# about 90 deg, with the randomised starts' +-30 deg (a linear policy on the world-frame
# quaternion trained at yaw 0 succeeds in 5% of its episodes at 90)
task_overrides:
  action_delay_s: [0.0, 0.08]
  start_euler_deg: [0.0, 0.0, 90.0]
seed: 0
ars:
  variant: V2-t
  iterations: 1000
  n_directions: 32
  top_directions: 16
  step_size: 0.05
  noise: 0.05
  rollouts_per_direction: 1
eval:
  every: 10
  episodes: 100
  success_target: 0.95
checkpoint_every: 10
