# DNBS for arm A "as through a drive bus": one tick of actuation delay and
# encoder noise (run with --set driver.actuation_delay_ticks=1
# --set driver.encoder_noise_counts=2). The structure of dnbs.yaml with lower
# gains and more damping: the delay costs the look-ahead deadbeat margin that
# the default relies on (the default is stable here but saturates half the time).
# Gains from a linear model of the loop with the delay (docs/tracking.md),
# refined by a short random search on the bus case (noise seeds 0 and 3).
type: dnbs
e2_sign: consistent
train_first: true
e1_rate: ahead
seed: 0
joints:
  - alpha:                  # joint 1, virtual control; inputs [x1, x1d(k+2)]
      exponents: [[0, 0], [1, 0], [0, 1]]
      scale: [1.0, 1.0]
      p0: 0.3
      q: 1.0e-3             # constant node: the integrator's drift
      q_terms: 1.0e-5       # the tanh terms
      r: 1.0e-6
      eta: 1.0
      error_gain: 11.67
      error_rate: 0.0264
      error_limit: 0.02     # rad
      output_limit: 3.0     # rad/s
      init_scale: 0.02
    u:                      # joint 1, torque; inputs [x1, x2, alpha]
      exponents: [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]
      scale: [1.0, 1.0, 1.0]
      p0: 0.3
      q: 1.0e-3
      q_terms: 1.0e-5
      r: 1.0e-6
      eta: 1.0
      error_gain: 3.655
      error_rate: 0.1756
      error_limit: 0.5      # rad/s
      output_limit: 150.0   # Nm, the shoulder drive's limit
      init_scale: 0.02
  - alpha:                  # joint 2, virtual control
      exponents: [[0, 0], [1, 0], [0, 1]]
      scale: [1.0, 1.0]
      p0: 0.3
      q: 1.0e-3
      q_terms: 1.0e-5
      r: 1.0e-6
      eta: 1.0
      error_gain: 6.017
      error_rate: 0.0294
      error_limit: 0.05
      output_limit: 5.0
      init_scale: 0.02
    u:                      # joint 2, torque
      exponents: [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]
      scale: [1.0, 1.0, 1.0]
      p0: 0.3
      q: 1.0e-3
      q_terms: 1.0e-5
      r: 1.0e-6
      eta: 1.0
      error_gain: 1.068
      error_rate: 0.0299
      error_limit: 0.5
      output_limit: 15.0    # Nm, the elbow drive's limit
      init_scale: 0.02
