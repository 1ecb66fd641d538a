# Decentralized PID for the three-link example arm: joints 1 and 2 as config/controllers/pid.yaml,
# the wrist with gains picked by hand (omega T about 0.35 for its 0.01 kg m^2 at 2.5 ms).
type: pid
kp: [40000.0, 2500.0, 200.0]
ki: [5.0e+5, 3.0e+4, 2000.0]
kd: [200.0, 10.0, 1.0]
