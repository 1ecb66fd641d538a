# Tuned by: rtctl tune --space config/tuning/dnbs.yaml --out config/controllers/dnbs_tuned.yaml --seed 2 --jobs 2
# From dnbs.yaml, seed 2, 160 candidates, score -4.454
# RMS error per joint [rad] by scenario: paper: 1.77e-05 / 4.67e-05; payload_1kg: 1.77e-05 / 5.21e-05; faster: 2.4e-05 / 0.000103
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
    q: 0.001
    q_terms: 1.0e-05
    r: 1.0e-06
    eta: 1.0
    error_gain: 20.8
    error_rate: 0.0237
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
    q: 0.001
    q_terms: 1.0e-05
    r: 1.0e-06
    eta: 1.0
    error_gain: 37.2
    error_rate: 0.0401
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
    q: 0.0956306
    q_terms: 1.0e-05
    r: 1.0e-06
    eta: 1.0
    error_gain: 11.6235
    error_rate: 0.0422902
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
    q: 0.0874818
    q_terms: 1.0e-05
    r: 1.0e-06
    eta: 1.0
    error_gain: 0.701662
    error_rate: 0.117451
    error_limit: 0.5
    output_limit: 15.0
    init_scale: 0.02
