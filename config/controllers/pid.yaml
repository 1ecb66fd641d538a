# Decentralized PID, model-free; gains for arm A at T = 2.5 ms with the torque
# applied in the same tick (docs/plant.md, Baselines: RMS 1.1e-4 / 2.0e-4 rad).
# With a one-tick actuation delay these go unstable: use kp [20000, 1500],
# ki [2.0e+5, 1.0e+4], kd [150, 8] there.
type: pid
kp: [40000.0, 2500.0]      # Nm/rad
ki: [5.0e+5, 3.0e+4]       # Nm/(rad s)
kd: [200.0, 10.0]          # Nm s/rad, on dq_d - dq
integral_limit: null       # Nm bound on |Ki I|; null: each joint's torque limit
