# Arm B: the Pelican prototype (Kelly, Santibanez, Loria, "Control of Robot
# Manipulators in Joint Space", Springer 2005).  No friction values are
# published for it: friction is zero here; set it with --set if wanted.
name: pelican
gravity: 9.81
payload: 0.0
# Limits: the paper's trajectory spans q1 0..0.96 rad at up to 1.01 rad/s and q2 -1.13..3.23 rad at
# up to 4.51 rad/s (the held-out cases of config/cases stay within the same); the limits leave a
# margin for tracking transients and a controlled stop.
links:
  - name: shoulder
    length: 0.26
    com: 0.0983
    mass: 6.5225
    inertia: 0.1213
    torque_limit: 150.0
    encoder_counts: 1024000
    q_min: -2.5              # rad: the watchdog faults outside [q_min, q_max]
    q_max: 2.5
    dq_max: 3.0              # rad/s: faults beyond; approaches move at half of it
  - name: elbow
    length: 0.26
    com: 0.0229
    mass: 2.0458
    inertia: 0.0116
    torque_limit: 15.0
    encoder_counts: 655300
    q_min: -3.5              # rad: the watchdog faults outside [q_min, q_max]
    q_max: 3.5
    dq_max: 8.0              # rad/s: faults beyond; approaches move at half of it
