# A constant target for a two-joint arm: a step from wherever the arm starts.
type: setpoint
q: [0.5, -0.5]    # rad, shoulder and elbow
