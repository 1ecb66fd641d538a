# rtctl's hand-designed DNBS for arm A (docs/tracking.md): the paper's two EKF-trained
# HONNs per joint, with the error conventions and EKF values that make them track.
# - e1_rate: ahead -- alpha is trained on e1 + tau (r(k) - r(k-1)) / T with r the
#   look-ahead error e1 + (x1d(k+2) - x1d(k)) = x1d(k+2) - x1(k): the sum of that term
#   hands alpha the reference's velocity (2 K1 tau ~ 1 of it) instead of waiting for
#   the integral;
# - u is trained on e2 + tau2 de2/T: the velocity loop's damping;
# - R << H'PH, so one EKF step moves the output by eta g e (g = error_gain): the
#   constant node is an integrator of known gain, designed on a linear model;
# - u's high-order terms: powers of tanh(x1) (the gravity shape) and tanh(c alpha),
#   cubed, a smooth sign of the commanded velocity, flat where alpha is within its
#   noise (at rest the plain tanh chatters), which learns the Coulomb friction the
#   integrator would otherwise rebuild at every reversal.  Their P(0) is about the
#   constant node's Q, so the constant node keeps the integral action and the terms
#   learn what tells them apart; a small Q floor, a leak (sigma-modification) and a
#   bound on each term's weight (projection) stop the drift that the loop's correlated
#   errors give their estimates (the constant node and tanh(c alpha) run away together
#   on slow trajectories and with encoder noise, unbounded);
# - alpha's terms learn a little, then stop (Q 0): left to drift (Q > 0) they grow a
#   proportional gain on the position error, in a direction no data hold back, until
#   the loop goes unstable after some minutes (docs/tracking.md);
# - error and output limits (anti-windup) for set-point steps and saturation.
# - hold_band: while the reference stands still and the measured error is zero, the
#   networks do not train and the joint holds its torque; without it the cascade
#   hunts a count either side against stiction (alpha's integral is a velocity command
#   that u integrates), with +-8.5 Nm torque swings at about 5 Hz on joint 1;
# Joint 2's loop gains are those rtctl tune found for it (dnbs_tuned.yaml's history).
# Arm A, paper trajectories, 20 s, cold start: see docs/tracking.md. Tuned for arm A
# (Pelican: dnbs_pelican.yaml; a one-tick delay: dnbs_bus.yaml).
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
      error_gain: 20.8      # 1/s per rad and tick
      error_rate: 0.0237    # s; 2 * 20.8 * 0.0237 = 0.99 of the reference velocity
      error_limit: 0.02     # rad
      output_limit: 3.0     # rad/s
      hold_band: 3.0e-6     # rad, half an encoder count: standing still on the reference, hold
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
      error_gain: 37.2      # Nm per rad/s and tick
      error_rate: 0.0401    # s
      error_limit: 0.5      # rad/s
      output_limit: 150.0   # Nm, the shoulder drive's limit
      init_scale: 0.02
  - alpha:                  # joint 2, virtual control
      exponents: [[0, 0], [1, 0], [0, 1]]
      scale: [1.0, 1.0]
      p0: 0.3
      p0_terms: 1.0e-3
      q: 0.0956306
      q_terms: 0.0
      r: 1.0e-6
      eta: 1.0
      error_gain: 11.6235
      error_rate: 0.0422902 # 2 * 11.6 * 0.0423 = 0.98 of the reference velocity
      error_limit: 0.05
      output_limit: 5.0
      hold_band: 4.8e-6     # half a count of the elbow's encoder
      init_scale: 0.02
    u:                      # joint 2, torque
      exponents: [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [0, 0, 3]]
      scale: [1.0, 1.0, 30.0]     # tanh(30 alpha)^3: joint 2 moves 2.5x faster, its alpha is noisier
      p0: 0.3
      p0_terms: 0.1         # ~ the constant node's Q, as joint 1
      q: 0.0874818
      q_terms: 1.0e-6
      leak_terms: 0.04
      bound_terms: 1.5      # Nm, 10 % of the drive's torque
      r: 1.0e-6
      eta: 1.0
      error_gain: 0.701662
      error_rate: 0.117451
      error_limit: 0.5
      output_limit: 15.0    # Nm, the elbow drive's limit
      init_scale: 0.02
