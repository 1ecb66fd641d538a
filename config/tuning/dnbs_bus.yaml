# Search space for DNBS on arm A through a drive bus (one-tick delay, 2 counts of
# noise), the same scenarios and budget as config/tuning/pid_bus.yaml: the error gains (integrator gains of the constant nodes)
# and the error-rate time constants (the damping) of both networks of both joints,
# log-uniform within a factor of 3 of the profile's values.
controller: ../controllers/dnbs_bus.yaml
duration: 10.0
budget: 160
backend: analytic
scenarios:
  paper: [driver.actuation_delay_ticks=1, driver.encoder_noise_counts=2]
  payload_1kg: [driver.actuation_delay_ticks=1, driver.encoder_noise_counts=2, robot.payload=1.0]
  faster: [driver.actuation_delay_ticks=1, driver.encoder_noise_counts=2, trajectory.joints.0.omega=6.0,
           trajectory.joints.1.omega=1.5]
parameters:
  joints.0.alpha.error_gain: {low: 3.9, high: 35.0, log: true}
  joints.0.alpha.error_rate: {low: 0.0088, high: 0.079, log: true}
  joints.0.u.error_gain: {low: 1.22, high: 11.0, log: true}
  joints.0.u.error_rate: {low: 0.0585, high: 0.527, log: true}
  joints.1.alpha.error_gain: {low: 2.0, high: 18.0, log: true}
  joints.1.alpha.error_rate: {low: 0.0098, high: 0.088, log: true}
  joints.1.u.error_gain: {low: 0.356, high: 3.2, log: true}
  joints.1.u.error_rate: {low: 0.01, high: 0.09, log: true}
