# Tuned by: rtctl tune --space config/tuning/dnbs_bus.yaml --out config/controllers/dnbs_bus_tuned.yaml --seed 1 --jobs 2
# From dnbs_bus.yaml, seed 1, 160 candidates, score -3.764
# RMS error per joint [rad] by scenario: paper: 7.1e-05 / 0.000282; payload_1kg: 7.15e-05 / 0.000516; faster: 9.36e-05 / 0.00038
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
    error_gain: 0.557389
    error_rate: 0.359134
    feedforward: 1.0
    error_limit: 0.02
    output_limit: 3.0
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
    error_gain: 6.68837
    error_rate: 0.139051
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
    q: 0.001
    q_terms: 0.0
    r: 1.0e-06
    eta: 1.0
    error_gain: 0.830416
    error_rate: 0.217363
    feedforward: 1.0
    error_limit: 0.05
    output_limit: 5.0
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
    p0_terms: 0.001
    q: 0.001
    q_terms: 1.0e-08
    leak_terms: 0.04
    bound_terms: 1.5
    r: 1.0e-06
    eta: 1.0
    error_gain: 0.475859
    error_rate: 0.0735494
    error_limit: 0.5
    output_limit: 15.0
    init_scale: 0.02
