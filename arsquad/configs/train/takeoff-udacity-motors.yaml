# Takeoff from 10 m to 150 m on the paper's vehicle, from randomised starts; practical settings.
name: takeoff-udacity-motors
task: takeoff
vehicle: udacity
control: motors
randomize_init: true
# TOR's constants (the paper's "suitable values"): with a closing reward that outweighs the
# distance term, the best policy creeps up so as to be closing on every step until the end; a
# stronger distance term makes arriving early and holding the target pay
task_overrides:
  runtime_s: 20.0
  takeoff:
    closing_reward: 0.1
    opening_penalty: 0.1
    crossing_bonus: 10.0
    distance_weight: 0.05
    hold_bonus: 0.5
seed: 0
ars:
  variant: V2-t
  iterations: 1000
  n_directions: 32
  top_directions: 16
  step_size: 0.03
  noise: 0.03
eval:
  every: 10
  episodes: 100
  success_target: 0.95
checkpoint_every: 10
