# Search space for the decentralized PID on arm A (nominal plant: torque in the
# same tick, encoder quantization).  Gains per joint, log-uniform over two
# decades or more around the hand-tuned profile.  Scored on the paper's
# trajectories and two variations of them; the held-out cases of
# config/cases/heldout.yaml are not among them.
controller: ../controllers/pid.yaml
duration: 10.0
budget: 160
backend: analytic
scenarios:
  paper: []
  payload_1kg: [robot.payload=1.0]
  faster: [trajectory.joints.0.omega=6.0, trajectory.joints.1.omega=1.5]
parameters:
  kp.0: {low: 2.0e+3, high: 3.0e+5, log: true}
  kp.1: {low: 1.0e+2, high: 2.0e+4, log: true}
  ki.0: {low: 1.0e+4, high: 1.0e+7, log: true}
  ki.1: {low: 1.0e+2, high: 5.0e+5, log: true}
  kd.0: {low: 10.0, high: 1000.0, log: true}
  kd.1: {low: 0.5, high: 50.0, log: true}
