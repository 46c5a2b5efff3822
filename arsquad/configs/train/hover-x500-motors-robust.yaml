# Hover on PX4's x500 (motors), trained to fly through a real link and a real vehicle: action
# latency 0-60 ms (up to 3 control periods), noisy state estimates, +-10 % mass, inertia and
# thrust, +-20 % motor lag, wind 0-3 m/s with 0.3 m/s gusts (tasks/config.py documents each
# option, its range and unit). Every draw is per episode. No observation latency: with 0-20 ms
# of it as well the motors policy reached 64 % on nominal episodes, with +-20 % mass and 0-40 ms
# it did not train at all (docs/robustness.md, "What trained"). It does not reach 95 % in this
# world either (75 % after its 2000 iterations), so --until-success runs them all.
name: hover-x500-motors-robust
task: hover
vehicle: x500
control: motors
randomize_init: true
task_overrides:
  action_delay_s: [0.0, 0.06]
  observation_delay_s: [0.0, 0.0]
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
    wind_speed_m_s: [0.0, 3.0]
    gust_std_m_s: 0.3
    gust_tau_s: 2.0
seed: 0
ars:
  variant: V2-t
  iterations: 2000
  n_directions: 32
  top_directions: 16
  step_size: 0.03
  noise: 0.03
  rollouts_per_direction: 2
eval:
  every: 10
  episodes: 100
  success_target: 0.95
checkpoint_every: 10
