# Hover on the paper's Udacity vehicle with direct motor commands, from randomised starts; fast and practical.
name: hover-udacity-motors
task: hover
vehicle: udacity
control: motors
randomize_init: true
seed: 0
ars:
  variant: V2-t
  iterations: 600
  n_directions: 32
  top_directions: 16
  step_size: 0.03
  noise: 0.03
  rollouts_per_direction: 1
eval:
  every: 10
  episodes: 100
  success_target: 0.95
checkpoint_every: 10
