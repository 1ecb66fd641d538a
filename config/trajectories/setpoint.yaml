# A constant target for a two-joint arm: approached from wherever the arm is (motion.start: run),
# or a step from there (motion.start: step, as config/cases/heldout.yaml does).
type: setpoint
q: [0.5, -0.5]    # rad, shoulder and elbow
