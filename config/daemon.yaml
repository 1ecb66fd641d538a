# The paper's experiment as the robot PC's service runs it (systemd/rtctl@.service,
# docs/install.md): real-time clock, running until stopped, telemetry, the status and
# command sockets in the directories systemd gives the service.  Copy it to
# /etc/rtctl/arm.yaml and change the driver section for the real drives.
#
# The service starts in hold: once the drives are enabled the arm is held where it is,
# and nothing moves until an operator says so (`rtctl ctl arm start`, docs/operator.md).
# So a restart after a crash or a watchdog kill never replays motion.
name: arm
robot: robots/arm_a.yaml
driver:
  backend: pymunk
controller: controllers/dnbs_tuned.yaml
trajectory: trajectories/paper.yaml
loop:
  period: 0.0025
  duration: .inf        # until SIGTERM / SIGINT (systemctl stop): a controlled stop (SS1)
  clock: realtime
watchdogs:
  # A late tick costs a held command (rtctl/runtime/watchdogs.py, docs/install.md "Late ticks"):
  # faults come from a gap between two commands longer than max_command_gap, or from late ticks
  # outnumbering on-time ones by overrun_threshold.  The simulated arm here holds a command as
  # long as it must (it has no command time-out), so its gap only has to outlast the ~100 ms
  # pauses a loaded VM gives every process (the arm's tracking suffers for them, install.md says
  # how much).  With real drives, delete this line (default 0.05 s) or set their command time-out.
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
  # The arm tracks the paper's trajectory within 4e-4 rad on the simulated clock; a joint this far
  # off its reference is not being controlled (a frozen measurement, a drive that does not follow, a
  # collision, a reference faster than alpha's clip: 0.48 rad).  Not the simulated runs' 0.05 rad:
  # on this shared VM stalls cost the arm 0.05 rad (35 ms) to 0.2 rad (60 ms), and the daemon rides
  # them out (docs/install.md).  On a robot PC whose loop keeps its deadlines, 0.05 rad will do.
  max_tracking_error: [0.2, 0.3]
safe_stop:
  # tracking error, joint limit, saturation: stop under feedback (SS1) rather than let the arm fall;
  # a driver fault or an implausible measurement cuts the torque at once whatever this says
  on_fault: ss1
  stop_timeout: 2.0
motion:
  start: hold
  max_speed: [0.5, 1.0]          # rad/s, approaches and moves
  max_acceleration: [1.0, 2.0]   # rad/s^2
  max_deceleration: [10.0, 20.0] # rad/s^2, the controlled stop
realtime:
  sched_fifo: true
  priority: 80
  mlockall: true
  gc: freeze
telemetry:
  # MCAP (Foxglove, PlotJuggler; `rtctl export` for a table): one file per start and per rotation
  # (strftime fields, expanded as each file opens; a name taken gets .1, .2 before .mcap), each
  # complete on its own; a file is never overwritten, so a restart keeps the last run's evidence
  path: $STATE_DIRECTORY/telemetry-%Y%m%d-%H%M%S.mcap
  chunk_rows: 400
  # Rotated by size, not time: this arm's 2 joints with DNBS's internals at 2.5 ms write about 310
  # bytes a tick compressed, 10.8 GB a day (450 MB an hour), and a full disk is the fault
  # telemetry_failed, which stops the arm; a byte cap bounds the disk whatever the joint count or the
  # period.  256 MiB is about 36 minutes of this arm, and 20 files, this run's and earlier runs'
  # together, are at most about 5.4 GB: the last 12 hours or so.
  rotate_bytes: 268435456   # 256 MiB
  keep: 20
status:
  socket: $RUNTIME_DIRECTORY/status.sock
commands:
  socket: $RUNTIME_DIRECTORY/control.sock
