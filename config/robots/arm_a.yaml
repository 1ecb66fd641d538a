# Arm A: CICESE-type two-link direct-drive arm (Reyes & Kelly, Mechatronics 2001),
# with the paper's motors (DM1200-A shoulder, DM1015-B elbow) and encoders.
# Angles from the downward vertical; joint 2 relative to link 1.
name: arm_a
gravity: 9.81        # m/s^2
payload: 0.0         # kg, point mass at the tip of link 2
# Limits: the paper's trajectory spans q1 0..0.96 rad at up to 1.01 rad/s and q2 -1.13..3.23 rad at
# up to 4.51 rad/s (the held-out cases of config/cases stay within the same); the limits leave a
# margin for tracking transients and a controlled stop.
links:
  - name: shoulder
    length: 0.45     # m
    com: 0.091       # m, joint axis to centre of mass
    mass: 23.902     # kg
    inertia: 1.266   # kg m^2 about the centre of mass
    viscous: 2.288   # Nm s/rad
    coulomb: 7.17    # Nm
    torque_limit: 150.0       # Nm, DM1200-A
    encoder_counts: 1024000   # counts/rev
    q_min: -2.5              # rad: the watchdog faults outside [q_min, q_max]
    q_max: 2.5
    dq_max: 3.0              # rad/s: faults beyond; approaches move at half of it
  - name: elbow
    length: 0.45
    com: 0.048
    mass: 3.880
    inertia: 0.093
    viscous: 0.175
    coulomb: 1.734
    torque_limit: 15.0        # Nm, DM1015-B
    encoder_counts: 655300
    q_min: -3.5              # rad: the watchdog faults outside [q_min, q_max]
    q_max: 3.5
    dq_max: 8.0              # rad/s: faults beyond; approaches move at half of it
