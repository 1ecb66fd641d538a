# The soak of the MIT protocol (CubeMars AK motors), short: the daemon against emulated motors in a
# process of their own, on the real-time clock. tests/test_soak.py runs it in CI.
name: ci_mit
run: arm_mit.yaml
duration: 40
seed: 2
window: 5
sample_every: 0.5
restart_sec: 0.5
bounds:
  rss_mb_per_hour: 2000
  fds_per_hour: 1000
  threads_per_hour: 1000
  latency_ratio: 20
  rms_ratio: 20
  warmup: 2
events:
  - {do: start, at: 1, expect: {state: run, within: 8000}}
  - {do: hold, at: 10, expect: {state: hold, within: 2000}}
  - {do: stop_replying, at: 14, joint: 2, expect: {state: fault, fault: driver_fault, stop: sto, within: 200}}
  - {do: restart, at: 16, expect: {exit: 1, restart_state: hold}}
  - {do: start, at: 22, expect: {state: run, within: 8000}}
  - {do: sigkill, at: 30, expect: {exit: -9, restart_state: hold}}
