# A soak on real drives (drives: bus): operator commands and stops only, no fault injection (rtctl
# soak refuses a drive event here). Copy arm_cia402.yaml to the rig's run file with its real bus and
# drives, name it in `run:`, and clear the space around the arm: the daemon moves it.
name: real_drives
run: arm_cia402.yaml
drives: bus
duration: 1800
seed: 3
window: 60
sample_every: 5
restart_sec: 20                 # the unit's RestartSec
repeat_every: 300
bounds:
  rss_mb_per_hour: 20
  fds_per_hour: 2
  threads_per_hour: 1
  latency_ratio: 2
  rms_ratio: 2
  warmup: 30
events:
  - {do: start, at: 5, expect: {state: run, within: 8000}}
  - {do: hold, at: 90, jitter: 30, expect: {state: hold, within: 2000}}
  - {do: move, at: 140, pose: [0.3, -0.4], expect: {state: hold, within: 8000}}
  - {do: start, at: 170, expect: {state: run, within: 8000}}
  - {do: stop, at: 240, expect: {state: stopped, stop: ss1, within: 1200}}
  - {do: sigterm, at: 250, expect: {exit: 0, restart_state: hold}}
