# Search space for DNBS on arm A (nominal plant), the same scenarios and budget as
# config/tuning/pid.yaml: the error gains (integrator gains of the constant nodes)
# and the error-rate time constants (the damping) of both networks of both joints,
# log-uniform within a factor of 3 of the profile's values.
controller: ../controllers/dnbs.yaml
duration: 10.0
budget: 96
backend: analytic
scenarios:
  paper: []
  payload_1kg: [robot.payload=1.0]
  faster: [trajectory.joints.0.omega=6.0, trajectory.joints.1.omega=1.5]
parameters:
  joints.0.alpha.error_gain: {low: 6.9, high: 62.4, log: true}
  joints.0.alpha.error_rate: {low: 0.0079, high: 0.0711, log: true}
  joints.0.u.error_gain: {low: 12.4, high: 111.6, log: true}
  joints.0.u.error_rate: {low: 0.0134, high: 0.120, log: true}
  joints.1.alpha.error_gain: {low: 3.67, high: 33.0, log: true}
  joints.1.alpha.error_rate: {low: 0.0121, high: 0.109, log: true}
  joints.1.u.error_gain: {low: 0.37, high: 3.33, log: true}
  joints.1.u.error_rate: {low: 0.0248, high: 0.223, log: true}
