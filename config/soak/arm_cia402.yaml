# The robot PC's daemon (config/daemon.yaml) with CiA 402 drives on CAN: what a soak runs. The
# drives are `rtctl emulate` of this file (its emulator section) on udp_multicast in an
# interface-local IPv6 group, so nothing leaves the machine; rtctl soak gives the bus a port of its
# own. On a rig, copy it and change the driver section for the real bus and drives.
name: arm_cia402
robot: ../robots/arm_a.yaml
driver:
  backend: can_servo
  bus: {interface: udp_multicast, channel: "ff01::7279:6374:6c", port: 43117}
  nodes: [1, 2]                 # shoulder, elbow
  command_timing: on_arrival
  # The loop waits this long for the drives' TPDOs after each SYNC, inside its tick: within the
  # period, so a TPDO that never comes costs no overrun. The drives here are a Python process on a
  # shared 2-core VM that stalls 10-30 ms now and then (docs/soak.md): four late cycles in a row
  # came under a busy core even with the drives at SCHED_FIFO, so a joint rides through up to 20
  # (50 ms, its reading stale and its command held, watchdogs.stale_ticks the same) before it faults.
  # On a robot PC with real drives, a few cycles are enough.
  tpdo_deadline: 0.002          # s
  tpdo_miss_limit: 20
  heartbeat_ms: 20
  heartbeat_timeout: 1.0        # s
  master_heartbeat_ms: 20
  drive_heartbeat_timeout_ms: 1000
  disable_timeout: 1.0          # s
emulator:
  command_timeout: 0.25         # s: a drive zeroes its torque without commands (the VM's pauses)
controller: ../controllers/dnbs_tuned.yaml
trajectory: ../trajectories/paper.yaml
loop:
  period: 0.0025
  duration: .inf
  clock: realtime
watchdogs:
  max_command_gap: 0.25
  overrun_threshold: 20
  saturation_time: 0.5
  saturation_action: fault
  # A torque chattering on and off the limit (one tick of actuation delay: 46 % / 68 % of ticks) is
  # never there saturation_time in a row; more than 35 % of any second at the limit faults.  Not the
  # simulated runs' 20 %: stalls of this shared VM make the arm catch up at the limit (bursts of 100 ms
  # stalls, one every 0.3 s, emulated on the simulated clock: 27 % of a second on the elbow).
  saturation_window: 1.0
  saturation_fraction: 0.35
  # as config/daemon.yaml: a lost joint faults, a stall of the VM (60 ms: 0.2 rad) does not
  max_tracking_error: [0.2, 0.3]
  stale_ticks: 20               # as driver.tpdo_miss_limit: the VM's stalls are ridden through
safe_stop:
  on_fault: ss1
  stop_timeout: 2.0
motion:
  start: hold
  max_speed: [0.5, 1.0]
  max_acceleration: [1.0, 2.0]
  max_deceleration: [10.0, 20.0]
realtime:
  sched_fifo: true
  priority: 80
  mlockall: true
  gc: freeze
telemetry:
  path: $STATE_DIRECTORY/telemetry-%Y%m%d-%H%M%S.mcap
  chunk_rows: 400
  rotate_bytes: 268435456
  keep: 40
status:
  socket: $RUNTIME_DIRECTORY/status.sock
commands:
  socket: $RUNTIME_DIRECTORY/control.sock
