# Tuned by: rtctl tune --space config/tuning/pid_bus.yaml --out config/controllers/pid_bus_tuned.yaml --seed 1 --jobs 2
# From pid_bus.yaml, seed 1, 160 candidates, score -3.587
# RMS error per joint [rad] by scenario: paper: 0.000156 / 0.000288; payload_1kg: 0.000165 / 0.000537; faster: 0.000192 / 0.000394
type: pid
kp: [32119.2, 1242.95]
ki: [301777.0, 27944.2]
kd: [282.876, 14.6438]
integral_limit: null
