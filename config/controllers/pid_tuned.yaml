# Tuned by: rtctl tune --space config/tuning/pid.yaml --out config/controllers/pid_tuned.yaml --seed 1 --jobs 2
# From pid.yaml, seed 1, 96 candidates, score -4.399
# RMS error per joint [rad] by scenario: paper: 3.07e-05 / 3.96e-05; payload_1kg: 3.16e-05 / 5.97e-05; faster: 3.5e-05 / 5.05e-05
type: pid
kp: [85827.8, 8276.33]
ki: [2289970.0, 247002.0]
kd: [766.042, 30.7665]
integral_limit: null
