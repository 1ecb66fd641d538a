# A three-link example arm: arm A with a light wrist link added.  It exists to
# prove that nothing in rtctl hard-codes two joints.
name: three_link
gravity: 9.81
payload: 0.0
# Limits as arm A's (config/robots/arm_a.yaml); the wrist's fit the paper-type reference it gets.
links:
  - {name: shoulder, length: 0.45, com: 0.091, mass: 23.902, inertia: 1.266,
     viscous: 2.288, coulomb: 7.17, torque_limit: 150.0, encoder_counts: 1024000,
     q_min: -2.5, q_max: 2.5, dq_max: 3.0}
  - {name: elbow, length: 0.45, com: 0.048, mass: 3.880, inertia: 0.093,
     viscous: 0.175, coulomb: 1.734, torque_limit: 15.0, encoder_counts: 655300,
     q_min: -3.5, q_max: 3.5, dq_max: 8.0}
  - {name: wrist, length: 0.20, com: 0.080, mass: 1.000, inertia: 0.004,
     viscous: 0.050, coulomb: 0.300, torque_limit: 5.0, encoder_counts: 655300,
     q_min: -2.5, q_max: 2.5, dq_max: 4.0}
