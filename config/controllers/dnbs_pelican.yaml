# DNBS for arm B (Pelican, config/robots/pelican.yaml): dnbs_tuned.yaml (arm A) with
# u's error gains, the velocity loops' integrator gains in Nm per rad/s and tick,
# scaled by the arms' inertia ratio (0.142 shoulder, 0.125 elbow) so that the loops
# keep their poles, and without the friction node: arm B's model has no friction,
# and the node's estimate, biased upwards by alpha's lead at the reversals, would
# settle at its bound (a 1.5 Nm relay on an elbow that needs 0.6 Nm: 1.3e-2 rad).
# No hold band either: with no stiction to absorb the mismatch, a held torque lets
# the arm drift to the band's edge (the table case: 1.2e-5 / 3.9e-5 against 4.4e-6 / 1.9e-5).
# Nothing else was tuned for arm B; docs/tracking.md has its figures.
type: dnbs
e2_sign: consistent
train_first: true
e1_rate: ahead
seed: 0
joints:
- alpha:
    exponents:
    - [0, 0]
    - [1, 0]
    - [0, 1]
    scale: [1.0, 1.0]
    p0: 0.3
    p0_terms: 0.001
    q: 0.001
    q_terms: 0.0
    r: 1.0e-06
    eta: 1.0
    error_gain: 20.556
    error_rate: 0.0241733
    error_limit: 0.02
    output_limit: 3.0
    init_scale: 0.02
  u:
    exponents:
    - [0, 0, 0]
    - [1, 0, 0]
    - [2, 0, 0]
    - [3, 0, 0]
    scale: [1.0, 1.0, 1.0]
    p0: 0.3
    p0_terms: 0.001
    q: 0.001
    q_terms: 1.0e-08
    leak_terms: 0.04
    bound_terms: 15.0
    r: 1.0e-06
    eta: 1.0
    error_gain: 4.884
    error_rate: 0.0377758
    error_limit: 0.5
    output_limit: 150.0
    init_scale: 0.02
- alpha:
    exponents:
    - [0, 0]
    - [1, 0]
    - [0, 1]
    scale: [1.0, 1.0]
    p0: 0.3
    p0_terms: 0.001
    q: 0.0956306
    q_terms: 0.0
    r: 1.0e-06
    eta: 1.0
    error_gain: 13.6995
    error_rate: 0.0369389
    error_limit: 0.05
    output_limit: 5.0
    init_scale: 0.02
  u:
    exponents:
    - [0, 0, 0]
    - [1, 0, 0]
    - [2, 0, 0]
    - [3, 0, 0]
    scale: [1.0, 1.0, 1.0]
    p0: 0.3
    p0_terms: 0.1
    q: 0.0874818
    q_terms: 1.0e-06
    leak_terms: 0.04
    bound_terms: 1.5
    r: 1.0e-06
    eta: 1.0
    error_gain: 0.08175
    error_rate: 0.117429
    error_limit: 0.5
    output_limit: 15.0
    init_scale: 0.02
