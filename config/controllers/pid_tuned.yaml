# Tuned by: rtctl tune --space config/tuning/pid.yaml --out config/controllers/pid_tuned.yaml --seed 1 --jobs 2
# From pid.yaml, seed 1, 160 candidates, score -4.477
# RMS error per joint [rad] by scenario: paper: 1.54e-05 / 5.27e-05; payload_1kg: 1.68e-05 / 8.33e-05; faster: 1.73e-05 / 6.98e-05
type: pid
kp: [184973.0, 5995.98]
ki: [7960470.0, 190335.0]
kd: [473.194, 24.4727]
integral_limit: null
