# Hover on PX4's x500 through collective thrust and body rates (flies PX4 SITL in offboard).
name: hover-x500-ctbr
task: hover
vehicle: x500
control: ctbr
randomize_init: true
# the real loop's latency (telemetry age + autopilot tick + link), randomised per episode; see
# bridge/pilot/README.md "Why the x500 ctbr policy flipped on real PX4"
task_overrides:
  action_delay_s: [0.0, 0.06]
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
