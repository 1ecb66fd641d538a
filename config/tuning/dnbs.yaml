# Search space for DNBS on arm A (nominal plant), with the scenarios and the budget of
# config/tuning/pid.yaml.  The PID searches its six gains; DNBS searches its loop gains,
# four per joint: each network's error gain (its constant node's integrator gain) and
# error-rate time constant (the damping), log-uniform around the hand-designed profile.
# The learned terms' settings (P(0), Q, leak, bound, the friction node's scale) stay
# as designed.
controller: ../controllers/dnbs.yaml
duration: 10.0
budget: 160
backend: analytic
scenarios:
  paper: []
  payload_1kg: [robot.payload=1.0]
  faster: [trajectory.joints.0.omega=6.0, trajectory.joints.1.omega=1.5]
parameters:
  joints.0.alpha.error_gain: {low: 5.0, high: 80.0, log: true}
  joints.0.alpha.error_rate: {low: 0.005, high: 0.1, log: true}
  joints.0.u.error_gain: {low: 5.0, high: 200.0, log: true}
  joints.0.u.error_rate: {low: 0.005, high: 0.3, log: true}
  joints.1.alpha.error_gain: {low: 3.0, high: 100.0, log: true}
  joints.1.alpha.error_rate: {low: 0.005, high: 0.2, log: true}
  joints.1.u.error_gain: {low: 0.1, high: 20.0, log: true}
  joints.1.u.error_rate: {low: 0.005, high: 0.5, log: true}
