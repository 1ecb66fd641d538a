# rtctl's default DNBS for arm A (docs/tracking.md): the paper's two EKF-trained
# HONNs per joint, with the error conventions and EKF values that make them track.
# - e1_rate: ahead -- alpha is trained on e1 + tau (r(k) - r(k-1)) / T with r the
#   look-ahead error x1d(k+2) - x1(k): the sum of that term hands alpha the
#   reference's velocity (2 K1 tau ~ 1 of it) instead of waiting for the integral;
# - u is trained on e2 + tau2 de2/T: the velocity loop's damping;
# - R << H'PH, so one EKF step moves the output by eta g e (g = error_gain): the
#   constant node is an integrator of known gain, designed on a linear model;
# - high-order terms only of clean inputs (alpha: x1, x1d(k+2); u: powers of
#   tanh(x1), the gravity shape), slowly drifting (q_terms), small P(0);
# - error and output limits (anti-windup) for set-point steps and saturation.
# Arm A, paper trajectories, 20 s, cold start: RMS 1.7e-5 / 2.3e-4 rad, no
# saturation; stable with 2 kg payload, 2x friction, 3 counts of noise, set-point
# steps, other trajectories. Unstable-free but poor with a one-tick delay (see
# dnbs_bus.yaml). Tuned for arm A (Pelican: dnbs_pelican.yaml).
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
      error_gain: 20.8      # 1/s per rad and tick
      error_rate: 0.0237    # s; 2 * 20.8 * 0.0237 = 0.99 of the reference velocity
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
      error_gain: 37.2      # Nm per rad/s and tick
      error_rate: 0.0401    # s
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
      error_gain: 11.0
      error_rate: 0.0364    # 2 * 11 * 0.0364 = 0.80 of the reference velocity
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
      error_gain: 1.11
      error_rate: 0.0743
      error_limit: 0.5
      output_limit: 15.0    # Nm, the elbow drive's limit
      init_scale: 0.02
