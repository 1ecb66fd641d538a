# The paper's experiment on arm B, the Pelican prototype (no friction published),
# with the same DNBS profile as arm A (tuned for arm A; see the README's figures).
name: paper_experiment_pelican
robot: robots/pelican.yaml
driver:
  backend: pymunk
controller: controllers/dnbs_pelican.yaml
trajectory: trajectories/paper.yaml
loop:
  period: 0.0025
  duration: 20.0
watchdogs:
  saturation_time: 0.5
  saturation_action: warn
  # This run spends no tick at the torque limit.  A torque chattering on and off it (one tick of
  # actuation delay: 46 % / 68 % of ticks at the limit) is never there saturation_time in a row:
  # more than a fifth of any second at the limit says so.
  saturation_window: 1.0
  saturation_fraction: 0.2
  # The 20 s run tracks within 1.0e-4 / 1.7e-4 rad (max |e|, rtctl run config/pelican.yaml);
  # a lost joint is 0.2 rad and more off (the elbow's reference sped up past alpha's 5 rad/s
  # clip: max 0.48 rad).  0.05 rad is 100 times the one and a quarter of the other.
  max_tracking_error: [0.05, 0.05]
