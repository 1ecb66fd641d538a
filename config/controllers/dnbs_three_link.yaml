# DNBS for the three-link example arm (config/robots/three_link.yaml): the structure
# of dnbs.yaml (the friction node, the terms' P(0), Q, leak and bound; joint 3, the
# wrist, as joint 2 with a 0.5 Nm bound and its 5 Nm torque limit) with the loop gains
# of the hand-tuned three-link PID (pid_three_link.yaml: Kp 40000 / 2500 / 200, Ki 5e5
# / 3e4 / 2000, Kd 200 / 10 / 1) carried over by the cascade's PID equivalence
# (docs/tracking.md §2, 30 % of Ki through alpha's integrator, feedforward 1), as
# dnbs_bus.yaml is.  The wrist's velocity error is clipped at 5 rad/s instead of 0.5:
# with its velocity gain of 1 Nm s/rad the smaller clip left it 0.5 Nm of authority
# and the start-up kick from the elbow threw it 0.8 rad off.  Untuned otherwise.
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
    error_gain: 1.875
    error_rate: 0.2544
    error_limit: 0.02
    output_limit: 3.0
    hold_band: 3.0e-06
    init_scale: 0.02
    feedforward: 1.0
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
    r: 1.0e-06
    eta: 1.0
    error_gain: 4.585
    error_rate: 0.109
    error_limit: 0.5
    output_limit: 150.0
    init_scale: 0.02
    leak_terms: 0.04
    bound_terms: 15.0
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
    error_gain: 2.25
    error_rate: 0.2681
    error_limit: 0.05
    output_limit: 5.0
    hold_band: 4.8e-06
    init_scale: 0.02
    feedforward: 1.0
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
    r: 1.0e-06
    eta: 1.0
    error_gain: 0.2176
    error_rate: 0.1149
    error_limit: 0.5
    output_limit: 15.0
    init_scale: 0.02
    leak_terms: 0.04
    bound_terms: 1.5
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
    error_gain: 1.5
    error_rate: 0.3212
    error_limit: 0.05
    output_limit: 5.0
    hold_band: 4.8e-06
    init_scale: 0.02
    feedforward: 1.0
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
    r: 1.0e-06
    eta: 1.0
    error_gain: 0.01816
    error_rate: 0.1377
    error_limit: 5.0
    output_limit: 5.0
    init_scale: 0.02
    leak_terms: 0.04
    bound_terms: 0.5
