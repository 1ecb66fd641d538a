# The paper's experiment through the MIT (mini-cheetah) protocol of CubeMars AK-series motors,
# on python-can's in-process `virtual` bus: for tests and programs that run the emulator in a
# thread of the same process (rtctl.emulators.mit.MitEmulator(...).start()); with nobody else
# on a virtual bus, `rtctl run` alone cannot open the motors.
#
# Pure torque mode (kp = kd = 0).  The ranges are the emulated motor model's; arm A's motors
# are not AK motors, so they are chosen to fit arm A: t_max = the robot's torque limits
# (12 bits: 0.073 Nm shoulder, 0.0073 Nm elbow), p_max just above the trajectories
# (16 bits: 46 urad shoulder, 122 urad elbow; an AK80-9's 12.5 rad would be 381 urad, 18x the
# shoulder's rms tracking error on the direct backend), v_max above the peak velocities
# (12 bits: 1.0 and 2.9 mrad/s).
name: paper_experiment_mit_virtual
robot: robots/arm_a.yaml
driver:
  backend: mit_servo
  bus: {interface: virtual, channel: rtctl_mit}
  motors: [1, 2]                # shoulder, elbow
  master_id: 0                  # the motors reply on CAN id 0, driver id in byte 0
  p_max: [1.5, 4.0]             # rad
  v_max: [2.0, 6.0]             # rad/s; the 20 s run peaks at 1.02 and 4.54 rad/s
  t_max: [150.0, 15.0]          # Nm
  reply_deadline: 0.25          # s: generous (other processes share 2 cores); the simulated clock
                                # does not wait for real time, only for the bus
  miss_limit: 1
# The emulated drives' side: read by `rtctl emulate` (rtctl keys emulator), not by the daemon.
emulator:
  command_timeout: 0.5        # s (wall clock): a motor zeroes its torque without commands
controller: controllers/dnbs_tuned.yaml
trajectory: trajectories/paper.yaml
loop:
  period: 0.0025
  duration: 20.0
  clock: simulated
watchdogs:
  saturation_time: 0.5
  saturation_action: warn
  # This run spends no tick at the torque limit.  A torque chattering on and off it (one tick of
  # actuation delay: 46 % / 68 % of ticks at the limit) is never there saturation_time in a row:
  # more than a fifth of any second at the limit says so.
  saturation_window: 1.0
  saturation_fraction: 0.2
  # The 20 s run tracks within 1.3e-4 / 3.0e-4 rad (max |e| of the run against the emulator);
  # a lost joint is 0.2 rad and more off (the elbow's reference sped up past alpha's 5 rad/s
  # clip: max 0.48 rad).  0.05 rad is 100 times the one and a quarter of the other.
  max_tracking_error: [0.05, 0.05]
telemetry:
  path: ""
