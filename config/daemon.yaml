# The paper's experiment as the robot PC's service runs it (systemd/rtctl@.service,
# docs/install.md): real-time clock, running until stopped, telemetry and the status
# socket in the directories systemd gives the service.  Copy it to /etc/rtctl/arm.yaml
# and change the driver section for the real drives.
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
safe_stop:
  on_fault: sto
  ramp_time: 0.2
realtime:
  sched_fifo: true
  priority: 80
  mlockall: true
  gc: freeze
telemetry:
  # one file per start (strftime fields), so a restart never overwrites the last run's evidence
  path: $STATE_DIRECTORY/telemetry-%Y%m%d-%H%M%S.csv
  chunk_rows: 400
status:
  socket: $RUNTIME_DIRECTORY/status.sock
