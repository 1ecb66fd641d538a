# Tuned by: rtctl tune --space config/tuning/dnbs_bus.yaml --out config/controllers/dnbs_bus_tuned.yaml --seed 1 --jobs 2
# From dnbs_bus.yaml, seed 1, 160 candidates, score -3.083
# RMS error per joint [rad] by scenario: paper: 0.000266 / 0.00206; payload_1kg: 0.000259 / 0.00209; faster: 0.000311 / 0.00344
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
    error_gain: 8.50845
    error_rate: 0.0485633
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
    error_gain: 1.25586
    error_rate: 0.452676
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
    q: 0.001
    q_terms: 1.0e-05
    r: 1.0e-06
    eta: 1.0
    error_gain: 2.96299
    error_rate: 0.0242914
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
    q: 0.001
    q_terms: 1.0e-05
    r: 1.0e-06
    eta: 1.0
    error_gain: 0.628828
    error_rate: 0.0752203
    error_limit: 0.5
    output_limit: 15.0
    init_scale: 0.02
