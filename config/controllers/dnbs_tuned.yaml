# Tuned by: rtctl tune --space config/tuning/dnbs.yaml --out config/controllers/dnbs_tuned.yaml --seed 2 --jobs 2
# From dnbs.yaml, seed 2, 160 candidates, score -4.630
# RMS error per joint [rad] by scenario: paper: 9.95e-06 / 3.13e-05; payload_1kg: 1.03e-05 / 4.3e-05; faster: 1.4e-05 / 8.62e-05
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
    hold_band: 3.0e-06
    init_scale: 0.02
  u:
    exponents:
    - [0, 0, 0]
    - [1, 0, 0]
    - [2, 0, 0]
    - [3, 0, 0]
    - [0, 0, 3]
    scale: [1.0, 1.0, 300.0]
    p0: 0.3
    p0_terms: 0.001
    q: 0.001
    q_terms: 1.0e-08
    leak_terms: 0.04
    bound_terms: 15.0
    r: 1.0e-06
    eta: 1.0
    error_gain: 34.2836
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
    hold_band: 4.8e-06
    init_scale: 0.02
  u:
    exponents:
    - [0, 0, 0]
    - [1, 0, 0]
    - [2, 0, 0]
    - [3, 0, 0]
    - [0, 0, 3]
    scale: [1.0, 1.0, 30.0]
    p0: 0.3
    p0_terms: 0.1
    q: 0.0874818
    q_terms: 1.0e-06
    leak_terms: 0.04
    bound_terms: 1.5
    r: 1.0e-06
    eta: 1.0
    error_gain: 0.652843
    error_rate: 0.117429
    error_limit: 0.5
    output_limit: 15.0
    init_scale: 0.02
