# PD plus gravity compensation, centralized and model-based (g(q) from the robot
# file); gains for arm A (docs/plant.md, Baselines: RMS 2.2e-3 / 4.1e-3 rad).
type: pd_gravity
kp: [5000.0, 500.0]        # Nm/rad
kv: [60.0, 5.0]            # Nm s/rad
