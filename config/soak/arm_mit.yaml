# The robot PC's daemon (config/daemon.yaml) with MIT-protocol motors (CubeMars AK) on CAN: what a
# MIT soak runs. The motors are `rtctl emulate` of this file on udp_multicast in an interface-local
# IPv6 group, so nothing leaves the machine; rtctl soak gives the bus a port of its own.
name: arm_mit
robot: ../robots/arm_a.yaml
driver:
  backend: mit_servo
  bus: {interface: udp_multicast, channel: "ff01::7279:6374:6d", port: 43119}
  motors: [1, 2]                # shoulder, elbow
  master_id: 0
  p_max: [1.5, 4.0]             # rad
  v_max: [2.0, 6.0]             # rad/s
  t_max: [150.0, 15.0]          # Nm
  # within the period, so a reply that never comes costs no overrun; the motors are a Python process
  # on a shared 2-core VM that stalls 10-30 ms now and then, so a joint rides through 20 missed
  # replies (50 ms, its reading stale, watchdogs.stale_ticks the same) before it faults (docs/soak.md)
  reply_deadline: 0.002         # s
  miss_limit: 20
emulator:
  command_timeout: 0.5          # s: a motor zeroes its torque without commands (the VM's pauses)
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
  stale_ticks: 20               # as driver.miss_limit: the VM's stalls are ridden through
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
