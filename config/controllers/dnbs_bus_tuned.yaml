# Tuned by: rtctl tune --space config/tuning/dnbs_bus.yaml --out config/controllers/dnbs_bus_tuned.yaml --seed 1 --jobs 2 --json /tmp/tune/dnbs_bus.json
# From dnbs_bus.yaml, seed 1, 96 candidates, score -2.631
# RMS error per joint [rad] by scenario: paper: 0.0019 / 0.0016; payload_1kg: 0.0019 / 0.00191; faster: 0.00273 / 0.00243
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
    error_gain: 3.9
    error_rate: 0.0088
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
    error_gain: 2.32493
    error_rate: 0.372025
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
    error_gain: 4.33448
    error_rate: 0.0268216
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
    error_gain: 2.86559
    error_rate: 0.0176403
    error_limit: 0.5
    output_limit: 15.0
    init_scale: 0.02
