# The paper's hover experiment (Section IV.A): 200 iterations ("number of steps"), episode
# length 1000 (20 s at 50 Hz), learning rate 0.01, 16 directions, 4 best. The paper gives no
# exploration noise; 0.03 is in the usual range. Starts exactly at (0, 0, 10) as in the paper.
name: paper-hover-udacity
task: hover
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
