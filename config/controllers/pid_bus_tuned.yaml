# Tuned by: rtctl tune --space config/tuning/pid_bus.yaml --out config/controllers/pid_bus_tuned.yaml --seed 1 --jobs 2
# From pid_bus.yaml, seed 1, 96 candidates, score -3.598
# RMS error per joint [rad] by scenario: paper: 0.000127 / 0.000349; payload_1kg: 0.000131 / 0.000639; faster: 0.00015 / 0.000463
type: pid
kp: [24764.7, 1789.96]
ki: [565103.0, 18640.9]
kd: [348.899, 14.7981]
integral_limit: null
