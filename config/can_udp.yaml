# The paper's experiment (config/default.yaml) through CAN: DNBS on arm A at T = 2.5 ms for
# 20 s, the arm being CiA 402 drives emulated on the pymunk plant in another process, the
# CAN bus being python-can's udp_multicast on this machine: an interface-local IPv6 group
# (ff01::/16, scope 1: the kernel loops it back and never puts it on a network link) and a
# port of its own.  A LAN group (an IPv4 group, or ff02::/ff05:: and wider) would send every
# frame to every host on the segment: never use one for tests or demos.
#
#   rtctl emulate config/can_udp.yaml &      # the drives; stop with SIGTERM or SIGINT
#   rtctl run config/can_udp.yaml            # the daemon
#
# For real drives change only `bus` (e.g. {interface: socketcan, channel: can0}), the
# node ids and the units; see docs/can.md.
name: paper_experiment_can_udp
robot: robots/arm_a.yaml
driver:
  backend: can_servo
  bus: {interface: udp_multicast, channel: "ff01::7279:6374:6c", port: 43115}
  nodes: [1, 2]                 # shoulder, elbow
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
emulator:
  command_latency: 0.0        # s of plant time from SYNC to a command acting
  command_timeout: 0.05       # s: a drive zeroes its torque without commands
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
  # The 20 s run tracks within 1.4e-4 / 3.7e-4 rad (max |e|, as config/can_virtual.yaml);
  # a lost joint is 0.2 rad and more off (the elbow's reference sped up past alpha's 5 rad/s
  # clip: max 0.48 rad).  0.05 rad is 100 times the one and a quarter of the other.
  max_tracking_error: [0.05, 0.05]
telemetry:
  path: ""
