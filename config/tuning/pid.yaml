# Search space for the decentralized PID on arm A: gains per joint, log-uniform
# over two decades or more around the hand-tuned profile.  Scored on the paper's
# trajectories with and without a drive bus (one-tick delay, 2 counts of noise),
# a payload and doubled friction.
controller: ../controllers/pid.yaml
duration: 10.0
budget: 64
backend: analytic
scenarios:
  paper: []
  bus: [driver.actuation_delay_ticks=1, driver.encoder_noise_counts=2]
  payload_friction: [robot.payload=2.0, robot.links.0.coulomb=14.34, robot.links.1.coulomb=3.468,
                     robot.links.0.viscous=4.576, robot.links.1.viscous=0.35]
parameters:
  kp.0: {low: 2.0e+3, high: 3.0e+5, log: true}
  kp.1: {low: 1.0e+2, high: 2.0e+4, log: true}
  ki.0: {low: 1.0e+4, high: 5.0e+6, log: true}
  ki.1: {low: 1.0e+2, high: 3.0e+5, log: true}
  kd.0: {low: 10.0, high: 1000.0, log: true}
  kd.1: {low: 0.5, high: 50.0, log: true}
