# Search space for DNBS on arm A through a drive bus (one-tick delay, 2 counts of
# noise), with the scenarios and the budget of config/tuning/pid_bus.yaml.  As the
# PID's search is over its six gains around the hand-tuned pid_bus.yaml, this one is
# over the cascade's loop gains around dnbs_bus.yaml (those same hand-tuned gains,
# carried over): per joint, each network's error gain (its constant node's
# integrator gain) and error-rate time constant, log-uniform within 5x.  The
# feedforward (1) and the learned terms' settings stay.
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
  joints.0.alpha.error_gain: {low: 0.2, high: 5.0, log: true}
  joints.0.alpha.error_rate: {low: 0.063, high: 1.0, log: true}
  joints.0.u.error_gain: {low: 0.55, high: 14.0, log: true}
  joints.0.u.error_rate: {low: 0.027, high: 0.67, log: true}
  joints.1.alpha.error_gain: {low: 0.19, high: 4.7, log: true}
  joints.1.alpha.error_rate: {low: 0.097, high: 1.0, log: true}
  joints.1.u.error_gain: {low: 0.019, high: 0.48, log: true}
  joints.1.u.error_rate: {low: 0.042, high: 1.0, log: true}
