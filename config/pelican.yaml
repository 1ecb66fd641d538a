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
