# The paper's experiment (section 5.3) on the simulated arm A:
# DNBS control of both joints along the paper's trajectories, T = 2.5 ms, 20 s,
# on the pymunk rigid-body plant with friction, torque limits and encoder quantization.
name: paper_experiment
robot: robots/arm_a.yaml
driver:
  backend: pymunk
controller: controllers/dnbs_tuned.yaml   # dnbs.yaml with joint 2 tuned by rtctl tune (docs/tracking.md)
trajectory: trajectories/paper.yaml
loop:
  period: 0.0025     # s (400 Hz)
  duration: 20.0     # s, the paper's t in eq. 27
  clock: simulated
watchdogs:
  saturation_time: 0.5
  saturation_action: warn
  # This run spends no tick at the torque limit.  A torque chattering on and off it (one tick of
  # actuation delay: 46 % / 68 % of ticks at the limit) is never there saturation_time in a row:
  # more than a fifth of any second at the limit says so.
  saturation_window: 1.0
  saturation_fraction: 0.2
  # The 20 s run tracks within 1.3e-4 / 3.9e-4 rad (max |e|, rtctl run config/default.yaml);
  # a lost joint is 0.2 rad and more off (the elbow's reference sped up past alpha's 5 rad/s
  # clip: max 0.48 rad).  0.05 rad is 100 times the one and a quarter of the other.
  max_tracking_error: [0.05, 0.05]
telemetry:
  path: ""
