# Computed torque with the robot file's model, centralized and model-based;
# docs/plant.md, Baselines (exact model incl. friction: RMS 7.2e-5 / 5.7e-5 rad).
type: computed_torque
kp: [10000.0, 10000.0]     # 1/s^2: natural frequency 100 rad/s
kv: [200.0, 200.0]         # 1/s: critically damped
friction_compensation: true
