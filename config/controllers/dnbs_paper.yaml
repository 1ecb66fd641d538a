# DNBS with the paper's literal values (section 5.2): P(0) = 100, Q = 1000,
# R = 1e12, random initial weights, eq. 26 exactly as printed (e2 = x2 - alpha),
# tanh of the raw inputs, outputs from w(k) and the update after them.
# Kept to reproduce the paper as written: the Kalman gain stays below 1e-5, the
# weights barely move and the torque stays near zero (docs/dnbs.md, "Scale").
type: dnbs
e2_sign: paper
train_first: false
seed: 0
joints:
  - alpha: &paper_net
      terms: degree2     # the paper gives no term set
      p0: 100.0
      q: 1000.0
      r: 1.0e+12
      eta: 1.0
      error_gain: 1.0
      init_scale: 0.1    # "initialized in a random way"; no scale given
    u: *paper_net
  - alpha: *paper_net
    u: *paper_net
