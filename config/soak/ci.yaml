# The soak CI runs on every change (.ci/run): the daemon against emulated CiA 402 drives in a
# process of their own, on the real-time clock, for 120 s, every kind of event at least once
# (ci_mit.yaml, which tests/test_soak.py runs, has the MIT protocol's).
# Each expectation is what the daemon must do (docs/soak.md).
name: ci
run: arm_cia402.yaml
duration: 120
seed: 1
window: 10
sample_every: 1
restart_sec: 1
# A drive back from bus-off is in Fault, as drives latch a lost bus (rtctl/emulators/cia402.py, docs/can.md):
# the restart that follows is the operator's acknowledgement, so the daemon resets drives found in Fault at
# enable. An explicit choice of this campaign, not of the run file, which stays what the unit runs.
overrides: ["driver.fault_reset=true"]
bounds:
  # 120 s is too short to fit a slope to a few MB of noise, and its few windows with the arm running
  # each begin a fresh process's learning (or hold a VM stall: 60 ms held still costs the elbow
  # 0.2 rad), so these bounds catch gross faults only; rig_1h.yaml's are the measure
  rss_mb_per_hour: 400
  fds_per_hour: 200
  threads_per_hour: 100
  latency_ratio: 5
  rms_ratio: 50
  warmup: 5
  # a start whose set-up fails (exit 3) is retried, as the unit retries it, once here (the stale SDO reply
  # that once failed one, "Unexpected response 0x43", is dropped by the set-up now: docs/soak.md)
  start_retries: 1
events:
  - {do: start, at: 2, expect: {state: run, within: 8000}}          # approach, then the trajectory
  - {do: cpu_hog, at: 10, duration: 4, expect: {state: run, within: 1600, throughout: true}}   # a busy core
  - {do: stall, at: 13, duration: 0.15, expect: {state: run, within: 800, throughout: true}}   # a VM stall
  - {do: emcy, at: 16, joint: 1, expect: {state: fault, fault: driver_fault, stop: sto, within: 80}}
  - {do: reset, at: 18, expect: {refused: true}}                     # a CAN drive's fault stays latched
  - {do: restart, at: 19, expect: {exit: 1, restart_state: hold}}    # exit 1: the fault was latched
  - {do: hold, at: 26, expect: {state: hold}}
  - {do: move, at: 27, pose: [0.3, 0.4], expect: {state: hold, within: 4000}}
  - {do: play, at: 34, trajectory: overload.yaml, expect: {state: fault, within: 8000}}     # an overload
  - {do: restart, at: 46, expect: {exit: 1, restart_state: hold}}
  - {do: start, at: 52, expect: {state: run, within: 8000}}
  # lost and late TPDOs: a joint rides through tpdo_miss_limit cycles (its reading stale), then the
  # drive faults; the loop never waits past tpdo_deadline, inside the period (arm_cia402.yaml)
  - {do: drop_tpdo, at: 60, joint: 2, duration: 0.2, expect: {state: fault, fault: driver_fault, stop: sto, within: 200}}
  - {do: restart, at: 62, expect: {restart_state: hold}}
  - {do: delay_tpdo, at: 66, joint: 1, duration: 0.2, parameter: 0.3, expect: {state: fault, fault: driver_fault, stop: sto, within: 200}}
  - {do: restart, at: 68, expect: {restart_state: hold}}
  - {do: jump, at: 74, joint: 2, parameter: 0.5, expect: {state: fault, fault: implausible_measurement, within: 40}}
  - {do: restart, at: 76, expect: {exit: 1, restart_state: hold}}
  # the drive is back 0.1 s later, in Fault and Pre-operational; the restart's set-up and fault reset bring it up
  - {do: bus_off, at: 82, joint: 1, expect: {state: fault, fault: driver_fault, within: 80}}
  - {do: restart, at: 84, expect: {exit: 1, restart_state: hold}}
  - {do: start, at: 90, expect: {state: run, within: 8000}}
  - {do: stop, at: 98, expect: {state: stopped, stop: ss1, within: 1200}}
  - {do: start, at: 101, expect: {refused: true}}                    # CAN drives are enabled once a process
  - {do: sigkill, at: 102, expect: {exit: -9, restart_state: hold}}
  - {do: stop_heartbeat, at: 108, joint: 1, expect: {state: fault, fault: driver_fault, within: 800}}
  - {do: sigterm, at: 111, expect: {exit: 1, restart_state: hold}}
  - {do: kill_drives, at: 115, expect: {state: fault, fault: driver_fault, within: 800}}    # a drive that dies
  - {do: restart, at: 118, expect: {exit: 1, restart_state: hold}}
