# The paper's experiment on the three-link example arm: nothing in rtctl is
# written for two joints.  The wrist follows a trajectory of the paper's family.
# The controller is the decentralized PID: the DNBS profile tuned for arm A does not
# carry over to this arm (controllers/dnbs_three_link.yaml diverges; see the README).
name: three_link_demo
robot: robots/three_link.yaml
driver:
  backend: pymunk
controller: controllers/pid_three_link.yaml
trajectory:
  type: paper
  joints:
    - {b: 0.7853981633974483, c: 0.17453292519943295, d: -2.0, omega: 5.0}
    - {b: 1.0471975511965976, c: 2.181661564992912, d: -1.8, omega: 1.0}
    - {b: 0.5, c: 0.3, d: -1.5, omega: 2.0}
loop:
  period: 0.0025
  duration: 20.0
