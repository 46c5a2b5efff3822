# Hover on PX4's x500 (ctbr), trained to fly through a real link and a real vehicle: action
# latency 0-60 ms and observation latency 0-40 ms (up to 3 and 2 control periods), noisy state
# estimates, +-10 % mass, inertia and thrust, +-20 % motor lag, wind 0-4 m/s with 0.3 m/s gusts
# (tasks/config.py documents each option, its range and unit). Every draw is per episode.
# +-20 % mass did not train (a linear policy has no integrator: 13 % success on this world after
# 1070 iterations, docs/robustness.md); docs/robustness.md has the figures.
name: hover-x500-ctbr-robust
task: hover
vehicle: x500
control: ctbr
randomize_init: true
task_overrides:
  action_delay_s: [0.0, 0.06]
  observation_delay_s: [0.0, 0.04]
  observation_noise:
    position_m: 0.005
    velocity_m_s: 0.015
    attitude_rad: 0.0025
    body_rates_rad_s: 0.015
  domain_randomization:
    mass_rel: 0.1
    inertia_rel: 0.1
    thrust_rel: 0.1
    motor_tau_rel: 0.2
    wind_speed_m_s: [0.0, 4.0]
    gust_std_m_s: 0.3
    gust_tau_s: 2.0
seed: 0
ars:
  variant: V2-t
  iterations: 2000
  n_directions: 32
  top_directions: 16
  step_size: 0.05
  noise: 0.05
  rollouts_per_direction: 2
eval:
  every: 10
  episodes: 100
  success_target: 0.95
checkpoint_every: 10
