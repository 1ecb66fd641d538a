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
telemetry:
  path: ""
