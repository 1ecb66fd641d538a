# The paper's experiment through CAN with a geared shoulder (docs/can.md, Gears): arm A's
# shoulder behind a 10:1 gear of 90 % efficiency, driven by a 5 Nm (rated) servo motor that
# gives 3.5 times its rated torque at peak; the elbow direct, as in config/can_virtual.yaml.
# 0x6071 / 0x6077 speak of the motor's torque, per mille of its rated 5 Nm: at the joint one
# per mille is 5 x 10 x 0.9 / 1000 = 0.045 Nm, and the 150 Nm limit is 3334 per mille, which
# the drive's own 0x6072 (3500 at power-on) allows.  Positions are per joint revolution: the
# motor's 2^17-count encoder behind the gear is 1310720 counts per joint revolution.
#
# On python-can's in-process `virtual` bus, as config/can_virtual.yaml (the emulator in a
# thread of the same process); two processes over udp_multicast:
#
#   rtctl emulate config/can_geared.yaml --set driver.bus.interface=udp_multicast \
#       --set driver.bus.channel=ff01::7279:6374:6c --set driver.bus.port=43116 &
#   rtctl run config/can_geared.yaml --set driver.bus.interface=udp_multicast \
#       --set driver.bus.channel=ff01::7279:6374:6c --set driver.bus.port=43116
name: paper_experiment_can_geared
robot: robots/arm_a.yaml
driver:
  backend: can_servo
  bus: {interface: virtual, channel: rtctl_can_geared}
  nodes: [1, 2]                 # shoulder, elbow
  gear_ratio: [10.0, 1.0]       # motor revolutions per joint revolution
  gear_efficiency: [0.9, 1.0]
  counts_per_rev: [1310720, 655300]   # per joint revolution: 2^17 x 10 on the shoulder; the elbow's own
  # The drives act on a command when it arrives (RPDO transmission type 255): DNBS at
  # these gains does not stand the one-tick delay of next_sync (docs/can.md, figures).
  command_timing: on_arrival
  tpdo_deadline: 0.25           # s: generous (other processes share 2 cores); the simulated clock
                                # does not wait for real time, only for the bus
  heartbeat_ms: 20
  heartbeat_timeout: 1.0        # s
  master_heartbeat_ms: 20
  drive_heartbeat_timeout_ms: 1000
  disable_timeout: 1.0          # s the safe stop waits for the statuswords: generous too
# The emulated drives' side: read by `rtctl emulate` (rtctl keys emulator), not by the daemon.
# Their gear is theirs, configured apart from the master's, as on a real arm.
emulator:
  rated_torque: [5.0, 15.0]     # Nm at the motor, 0x6076
  max_torque_permille: 3500     # 0x6072 at power-on: 3.5 x rated (the master lowers it to what it needs)
  gear_ratio: [10.0, 1.0]
  gear_efficiency: [0.9, 1.0]
  command_latency: 0.0          # s of plant time from SYNC to a command acting
  command_timeout: 0.05         # s: a drive zeroes its torque without commands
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
  # The 20 s run tracks within 1.5e-4 / 3.9e-4 rad (max |e| of the run against the emulator);
  # a lost joint is 0.2 rad and more off (the elbow's reference sped up past alpha's 5 rad/s
  # clip: max 0.48 rad).  0.05 rad is 100 times the one and a quarter of the other.
  max_tracking_error: [0.05, 0.05]
telemetry:
  path: ""
