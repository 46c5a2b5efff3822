# Hover on a Crazyflie 2.x with direct motor commands, from randomised starts. Its small inertia
# makes actions about four times as sensitive as on the x500: smaller noise and step.
name: hover-crazyflie-motors
task: hover
vehicle: crazyflie
control: motors
randomize_init: true
seed: 0
ars:
  variant: V2-t
  iterations: 3000
  n_directions: 32
  top_directions: 16
  step_size: 0.01
  noise: 0.005
  rollouts_per_direction: 1
eval:
  every: 10
  episodes: 100
  success_target: 0.95
checkpoint_every: 10
