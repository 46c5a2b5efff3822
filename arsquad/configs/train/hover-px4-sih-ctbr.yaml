# Hover on PX4's SIH quadrotor (airframe 10040) through collective thrust and body rates:
# flies PX4 SITL with SIH physics in offboard.
name: hover-px4-sih-ctbr
task: hover
vehicle: px4-sih
control: ctbr
randomize_init: true
# the real loop's latency (telemetry age, autopilot tick, link), randomised per episode, and
# the heading the autopilot hands over: PX4 SIH takes off facing north (SIH_LOC_YAW0 0), ENU yaw
# about 90 deg, with the randomised starts' +-30 deg (a linear policy on the world-frame
# quaternion trained at yaw 0 succeeds in 5% of its episodes at 90)
task_overrides:
  action_delay_s: [0.0, 0.04]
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
