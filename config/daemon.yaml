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
  overrun_threshold: 20
  max_consecutive_overruns: 5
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
