# DNBS for arm A "as through a drive bus": one tick of actuation delay and
# encoder noise (run with --set driver.actuation_delay_ticks=1
# --set driver.encoder_noise_counts=2). The structure of dnbs.yaml (the friction
# node, the terms' P(0), Q, leak and bound) with the loop gains of the hand-tuned
# delay PID (config/controllers/pid_bus.yaml: Kp 20000 / 1500, Ki 2e5 / 1e4,
# Kd 150 / 8) carried over by the cascade's PID equivalence (docs/tracking.md §2):
# with R << H'PH the constant nodes are integrators, and alpha (position PI plus the
# whole reference velocity, "feedforward: 1") into u (velocity PI) is a PID on the
# position error with Kd = g2 tau2 / T, Kp = Kd g1 tau1 / T + g2 / T,
# Ki T = Kd g1 + g2 g1 tau1 / T, plus a double integral g2 g1.  Here 30 % of Ki
# comes through alpha's integrator.  rtctl tune (config/tuning/dnbs_bus.yaml) starts
# from this profile, as the PID's search starts from pid_bus.yaml.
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
      p0_terms: 1.0e-3      # the tanh terms: small P(0) and no drift, see the header
      q: 1.0e-3             # constant node: the integrator's drift
      q_terms: 0.0
      r: 1.0e-6
      eta: 1.0
      error_gain: 1.0
      error_rate: 0.3148
      feedforward: 1.0
      error_limit: 0.02     # rad
      output_limit: 3.0     # rad/s
      init_scale: 0.02
    u:                      # joint 1, torque; inputs [x1, x2, alpha]
      exponents: [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [0, 0, 3]]
      scale: [1.0, 1.0, 300.0]    # tanh(300 alpha)^3: the sign of alpha beyond ~5 mrad/s, flat inside
      p0: 0.3
      p0_terms: 1.0e-3      # P(0) of the terms ~ the constant node's Q: they learn over many reversals
      q: 1.0e-3
      q_terms: 1.0e-8       # 1e-5 of the constant node's: a floor so that they keep learning
      leak_terms: 0.04      # 1/s: the terms forget over ~25 s, which slows their drift
      bound_terms: 15.0     # Nm, 10 % of the drive's torque: what a learned correction may add
      r: 1.0e-6
      eta: 1.0
      error_gain: 2.78
      error_rate: 0.1349
      error_limit: 0.5      # rad/s
      output_limit: 150.0   # Nm, the shoulder drive's limit
      init_scale: 0.02
  - alpha:                  # joint 2, virtual control
      exponents: [[0, 0], [1, 0], [0, 1]]
      scale: [1.0, 1.0]
      p0: 0.3
      p0_terms: 1.0e-3
      q: 1.0e-3
      q_terms: 0.0
      r: 1.0e-6
      eta: 1.0
      error_gain: 0.9375
      error_rate: 0.4872
      feedforward: 1.0
      error_limit: 0.05
      output_limit: 5.0
      init_scale: 0.02
    u:                      # joint 2, torque
      exponents: [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [0, 0, 3]]
      scale: [1.0, 1.0, 30.0]     # tanh(30 alpha)^3: joint 2 moves 2.5x faster, its alpha is noisier
      p0: 0.3
      p0_terms: 1.0e-3
      q: 1.0e-3
      q_terms: 1.0e-8
      leak_terms: 0.04
      bound_terms: 1.5      # Nm, 10 % of the drive's torque
      r: 1.0e-6
      eta: 1.0
      error_gain: 0.09578
      error_rate: 0.2088
      error_limit: 0.5
      output_limit: 15.0    # Nm, the elbow drive's limit
      init_scale: 0.02
