"""Layer 4, the runtime: the loop and everything that runs it.

The loop, its clock and watchdogs, the safe stop, real-time set-up, the
runner that builds a run from its config, the supervisor thread, the systemd
notify protocol, the status socket, weights files, telemetry and statistics.
Imports the control laws, the drivers' interface and registry, and the model.
"""
