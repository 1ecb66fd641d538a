# Search space for DNBS on arm A (nominal plant), with the scenarios, the budget and
# the number of parameters of config/tuning/pid.yaml.  Joint 1 of the base profile
# already tracks at 1.7e-5 rad; the search is over joint 2's networks: the error gains
# (the constant nodes' integrator gains), the error-rate time constants (the damping)
# and the process noise Q of the constant nodes (how fast they move), log-uniform.
controller: ../controllers/dnbs.yaml
duration: 10.0
budget: 160
backend: analytic
scenarios:
  paper: []
  payload_1kg: [robot.payload=1.0]
  faster: [trajectory.joints.0.omega=6.0, trajectory.joints.1.omega=1.5]
parameters:
  joints.1.alpha.error_gain: {low: 3.0, high: 100.0, log: true}
  joints.1.alpha.error_rate: {low: 0.005, high: 0.2, log: true}
  joints.1.u.error_gain: {low: 0.2, high: 20.0, log: true}
  joints.1.u.error_rate: {low: 0.005, high: 0.5, log: true}
  joints.1.alpha.q: {low: 1.0e-5, high: 1.0e-1, log: true}
  joints.1.u.q: {low: 1.0e-5, high: 1.0e-1, log: true}
