"""``rtctl emulate``: the emulated drives of a CAN run file, on its bus, until SIGTERM or SIGINT.

The drives' protocol follows the run file's ``driver.backend``; their own
options (faults, rated torques, the arm's start) are the run file's
``emulator`` section, which the daemon leaves out (``rtctl keys emulator``).
``--control PATH`` adds a Unix socket through which another process injects
faults and reads what the drives received (rtctl.tools.emulator_control).
"""
from __future__ import annotations

import importlib

from rtctl.emulators.bus import check_fault_joints
from rtctl.model.errors import ConfigError
from rtctl.runtime.config import load_run, load_section

# driver backend -> the emulator of its drives
EMULATORS = {
    "can_servo": "rtctl.emulators.cia402:DriveEmulator",
    "mit_servo": "rtctl.emulators.mit:MitEmulator",
}


def emulator_class(backend: str) -> type:
    """The emulator class of a driver backend's drives; ConfigError for a backend without one."""
    try:
        module, cls = EMULATORS[backend].split(":")
    except KeyError:
        raise ConfigError(f"driver.backend: {backend!r} has no emulated drives; rtctl emulate needs a run file "
                          f"of {' or '.join(sorted(EMULATORS))}") from None
    return getattr(importlib.import_module(module), cls)


def emulator_options(path, overrides: list[str], backend: str, n_joints: int):
    """The run file's ``emulator`` section for ``backend``'s drives, validated with the file's locations."""
    options = load_section(path, overrides, "emulator", emulator_class(backend).Options)
    check_fault_joints(options.faults, n_joints)
    return options


def build_emulator(path, overrides: list[str] = (), bus=None):
    """The emulator of a run file's drives (not started): the run's robot, period and driver
    section, and its ``emulator`` section."""
    cfg = load_run(path, overrides)
    options = emulator_options(path, overrides, cfg.driver.name, cfg.robot.n_joints)
    return emulator_class(cfg.driver.name)(cfg.robot, cfg.loop.period, cfg.driver.params, options, bus)


def serve(path, overrides: list[str], log, control: str | None = None) -> int:
    """``rtctl emulate``: serve in this process until SIGTERM or SIGINT; with ``control``, also the
    control socket at that path (rtctl.tools.emulator_control), removed at exit."""
    from rtctl.emulators.bus import serve_until_signalled
    emulator = build_emulator(path, overrides)
    if control is None:
        return serve_until_signalled(emulator, log)
    from rtctl.tools.emulator_control import ControlServer
    try:
        server = ControlServer(control, emulator, log)
    except BaseException:
        emulator.stop()                          # its bus is open already
        raise
    with server:
        code = serve_until_signalled(emulator, log, also=f"control socket {control}")
    counts = server.counters()
    log(f"control socket closed: {counts['answered']} answered, {counts['refused']} refused, "
        f"{counts['dropped']} dropped")
    return code
