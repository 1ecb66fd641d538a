# Decentralized PID for arm A through a drive bus (one-tick actuation delay):
# the best stable hand-tuned gains of docs/plant.md, Baselines (2.7e-4 / 5.5e-4 rad).
type: pid
kp: [20000.0, 1500.0]      # Nm/rad
ki: [2.0e+5, 1.0e+4]       # Nm/(rad s)
kd: [150.0, 8.0]           # Nm s/rad, on dq_d - dq
integral_limit: null
