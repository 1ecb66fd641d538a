# Held-out cases: variations no tuning space scores on.  `rtctl compare --cases`
# runs every profile on each; each case is a list of --set overrides on the run file
# (a whole section given as a file is relative to this file).
paper: []
other_family_1: [trajectory.joints.0.b=0.5, trajectory.joints.0.c=0.3, trajectory.joints.0.d=-1.0,
                 trajectory.joints.0.omega=3.0, trajectory.joints.1.b=-0.6, trajectory.joints.1.c=1.0,
                 trajectory.joints.1.d=-3.0, trajectory.joints.1.omega=2.0]
other_family_2: [trajectory.joints.0.b=1.2, trajectory.joints.0.c=0.1, trajectory.joints.0.d=-0.5,
                 trajectory.joints.0.omega=8.0, trajectory.joints.1.b=0.8, trajectory.joints.1.c=0.5,
                 trajectory.joints.1.d=-1.0, trajectory.joints.1.omega=0.5]
setpoint_step: [trajectory=../trajectories/setpoint.yaml, motion.start=step]   # a step: no approach
table: [trajectory=../trajectories/table_example.yaml]
payload_2kg: [robot.payload=2.0]
friction_x2: [robot.links.0.viscous=4.576, robot.links.0.coulomb=14.34, robot.links.1.viscous=0.35,
              robot.links.1.coulomb=3.468]
seed_7: [controller.seed=7]
noise_3_counts: [driver.encoder_noise_counts=3]
bus: [driver.actuation_delay_ticks=1, driver.encoder_noise_counts=2]
