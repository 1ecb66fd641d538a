# The paper's experiment through CAN on python-can's in-process `virtual` bus: for tests and
# programs that run the emulator in a thread of the same process
# (rtctl.emulators.cia402.DriveEmulator(...).start()); with nobody else on a virtual bus,
# `rtctl run` alone cannot open the drives.  Two processes: config/can_udp.yaml.
name: paper_experiment_can_virtual
robot: robots/arm_a.yaml
driver:
  backend: can_servo
  bus: {interface: virtual, channel: rtctl_can}
  nodes: [1, 2]                 # shoulder, elbow
  eds:                          # the drives' object dictionary: the set-up is checked against it first
    - file: eds/rtctl_emulated_drive.eds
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
telemetry:
  path: ""
