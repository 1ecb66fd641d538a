# A one-hour soak for a test rig or a desk machine: the CI campaign's kinds of event and more
# (lost and late TPDOs, bus-off, a drive that dies, an overload, operator moves), a 10-minute cycle
# played six times with seeded jitter, and tight bounds on growth and drift. The drives are
# emulated (the physics runs in `rtctl emulate`); for real drives use real_drives.yaml.
name: rig_1h
run: arm_cia402.yaml
duration: 3600
seed: 7
window: 60
sample_every: 5
restart_sec: 2
repeat_every: 600
# A drive back from bus-off is in Fault (rtctl/emulators/cia402.py, docs/can.md): the restart that follows is
# the operator's acknowledgement, so the daemon resets drives found in Fault at enable (as ci.yaml).
overrides: ["driver.fault_reset=true"]
bounds:
  rss_mb_per_hour: 20
  fds_per_hour: 2
  threads_per_hour: 1
  latency_ratio: 2
  rms_ratio: 2
  warmup: 30
events:
  - {do: start, at: 5, expect: {state: run, within: 8000}}
  - {do: cpu_hog, at: 60, jitter: 30, duration: 20, expect: {state: run, within: 8000, throughout: true}}
  # lost and late TPDOs: a joint rides through tpdo_miss_limit cycles (its reading stale), then the
  # drive faults; the loop never waits past tpdo_deadline, inside the period (arm_cia402.yaml)
  - {do: drop_tpdo, at: 120, joint: 2, duration: 0.2, expect: {state: fault, fault: driver_fault, stop: sto, within: 200}}
  - {do: restart, at: 122, expect: {restart_state: hold}}
  - {do: delay_tpdo, at: 130, joint: 1, duration: 0.2, parameter: 0.3, expect: {state: fault, fault: driver_fault, stop: sto, within: 200}}
  - {do: restart, at: 132, expect: {restart_state: hold}}
  - {do: hold, at: 150, expect: {state: hold, within: 2000}}
  - {do: move, at: 160, pose: [0.3, -0.4], expect: {state: hold, within: 8000}}
  - {do: start, at: 180, expect: {state: run, within: 8000}}
  - {do: stall, at: 200, duration: 0.15, expect: {state: run, within: 2000, throughout: true}}  # a VM stall
  - {do: emcy, at: 240, jitter: 20, joint: 2, expect: {state: fault, fault: driver_fault, stop: sto, within: 80}}
  - {do: restart, at: 265, expect: {exit: 1, restart_state: hold}}
  - {do: start, at: 280, expect: {state: run, within: 8000}}
  # the drive is back 0.1 s later, in Fault and Pre-operational; the restart's set-up and fault reset bring it up
  - {do: bus_off, at: 330, joint: 1, expect: {state: fault, fault: driver_fault, within: 80}}
  - {do: restart, at: 335, expect: {exit: 1, restart_state: hold}}
  - {do: start, at: 350, expect: {state: run, within: 8000}}
  - {do: jump, at: 400, jitter: 20, joint: 1, parameter: 0.5, expect: {state: fault, fault: implausible_measurement, within: 40}}
  - {do: restart, at: 425, expect: {exit: 1, restart_state: hold}}
  - {do: stop_heartbeat, at: 440, joint: 2, expect: {state: fault, fault: driver_fault, within: 800}}
  - {do: restart, at: 445, expect: {exit: 1, restart_state: hold}}
  - {do: start, at: 460, expect: {state: run, within: 8000}}
  # a drive that dies (the bus_off above no longer needs new drives): new ones are on the bus a moment later
  - {do: kill_drives, at: 490, expect: {state: fault, fault: driver_fault, within: 800}}
  - {do: restart, at: 495, expect: {exit: 1, restart_state: hold}}
  - {do: sigkill, at: 520, jitter: 30, expect: {exit: -9, restart_state: hold}}
  - {do: start, at: 560, expect: {state: run, within: 8000}}
  - {do: sigterm, at: 590, expect: {exit: 0, restart_state: hold}}
