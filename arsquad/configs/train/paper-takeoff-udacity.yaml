# The paper's takeoff experiment: from (0, 0, 10) m to (0, 0, 150) m, Euler angles zero, with the
# paper's hyperparameters (200 iterations, episode length 1000 = 20 s at 50 Hz, learning rate
# 0.01, 16 directions, 4 best; noise 0.03, not given in the paper).
name: paper-takeoff-udacity
task: takeoff
vehicle: udacity
control: motors
randomize_init: false
task_overrides:
  runtime_s: 20.0
seed: 0
ars:
  variant: V2-t
  iterations: 200
  n_directions: 16
  top_directions: 4
  step_size: 0.01
  noise: 0.03
eval:
  every: 10
  episodes: 10
  success_target: 0.95
checkpoint_every: 10
