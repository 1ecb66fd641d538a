# The paper's experiment on the three-link example arm: nothing in rtctl is
# written for two joints.  The wrist follows a trajectory of the paper's family.
# The controller is DNBS with the hand-tuned three-link PID's gains carried over
# (controllers/dnbs_three_link.yaml): 9.2e-5 / 4.0e-4 / 8.4e-4 rad on pymunk, against
# the PID's own 1.2e-4 / 4.6e-4 / 1.1e-3 (--set controller=controllers/pid_three_link.yaml).
name: three_link_demo
robot: robots/three_link.yaml
driver:
  backend: pymunk
controller: controllers/dnbs_three_link.yaml
trajectory:
  type: paper
  joints:
    - {b: 0.7853981633974483, c: 0.17453292519943295, d: -2.0, omega: 5.0}
    - {b: 1.0471975511965976, c: 2.181661564992912, d: -1.8, omega: 1.0}
    - {b: 0.5, c: 0.3, d: -1.5, omega: 2.0}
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
  # The 20 s run tracks within 4.6e-4 / 1.8e-3 / 3.2e-3 rad (max |e|, rtctl run config/three_link.yaml);
  # a lost joint is 0.2 rad and more off (arm A's elbow with its reference sped up past alpha's
  # 5 rad/s clip: max 0.48 rad).  0.05 rad is 15 times the wrist's and a quarter of the other.
  max_tracking_error: [0.05, 0.05, 0.05]
