"""What the tests share: paths, the reference robots, how to start rtctl, and the local-CAN guard.

The tests run against the installed rtctl (``pip install '.[test]'``, or
``pip install -e '.[test]'`` while developing): its ``drivers/`` folder
installs as ``rtctl.drivers``, which the checkout's ``rtctl/`` folder alone
does not have.  Commands are started the way a user starts them, as the
``rtctl`` console script beside this Python.
"""
from __future__ import annotations

import dataclasses
import ipaddress
import os
import pty
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rtctl.model.robot import Robot
from rtctl.runtime.config import load_robot

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
ROBOTS = CONFIG / "robots"
RTCTL = [str(Path(sys.executable).with_name("rtctl"))]

# The udp_multicast group of every test and demo file: interface-local (scope 1), so the kernel
# loops it back and never puts a frame on a network link.
LOCAL_GROUP = "ff01::7279:6374:6c"
# A tuning space small enough for a test: two parameters of the PID profile, two scenarios, 0.5 s runs
TUNE_SPACE = f"""\
controller: {CONFIG}/controllers/pid.yaml
duration: 0.5
budget: 5
scenarios:
  paper: []
  payload: [robot.payload=1.0]
parameters:
  kp.0: {{low: 1.0e+4, high: 1.0e+5, log: true}}
  kd.1: {{low: 1.0, high: 20.0}}
"""


def arm_a_robot() -> Robot:
    return load_robot(ROBOTS / "arm_a.yaml")


def pelican_robot() -> Robot:
    return load_robot(ROBOTS / "pelican.yaml")


def three_link_robot() -> Robot:
    return load_robot(ROBOTS / "three_link.yaml")


def without_friction(robot: Robot) -> Robot:
    """The same robot with viscous and Coulomb friction set to zero."""
    links = tuple(dataclasses.replace(lk, viscous=0.0, coulomb=0.0) for lk in robot.links)
    return dataclasses.replace(robot, links=links)


def wait_for(condition, timeout: float = 5.0, poll: float = 0.005) -> bool:
    """True once ``condition()`` is, False if ``timeout`` seconds pass first (generous: a shared VM stalls)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll)
    return True


def in_private_network_namespace() -> bool:
    """True if loopback is this process's only network interface (``unshare -n``: nothing can leave)."""
    return [name for _, name in socket.if_nameindex()] == ["lo"]


def check_local_channel(channel: str) -> None:
    """Refuse a udp_multicast group that routes out of the network card.

    On these machines an IPv4 group or an IPv6 group wider than interface-local
    (ff02::, python-can's default ff15::, ...) leaves through eth0 and reaches
    every host on the segment; only ff01::/16 stays in the kernel.  Inside a
    private network namespace any group is local.
    """
    if in_private_network_namespace():
        return
    try:
        group = ipaddress.ip_address(channel)
    except ValueError:
        raise AssertionError(f"udp_multicast channel {channel!r} is not a multicast address") from None
    local = group.version == 6 and group.is_multicast and (int(group) >> 112) & 0xF == 1
    if not local:
        raise AssertionError(
            f"udp_multicast channel {channel} would send test frames out of the network card: use an "
            f"interface-local IPv6 group (ff01::/16, e.g. {LOCAL_GROUP}) or run in a private network namespace")


def skip_without_a_private_tmpfs(folder: Path) -> None:
    """Mounting a tmpfs needs a private mount namespace, i.e. root or a user namespace (CI runs as root)."""
    probe = subprocess.run(["unshare", "--mount", "--propagation", "private", "sh", "-c",
                            f'mount -t tmpfs -o size=64k tmpfs "{folder}"'], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a private tmpfs here: {probe.stderr.strip()}")


def run_on_a_terminal(args: list[str], stdout_too: bool = False, timeout: float = 300.0) -> tuple[int, bytes]:
    """Run ``args`` with stderr (and stdout, if ``stdout_too``) on a pseudo-terminal; its exit code
    and every byte it wrote there, read until the process closes its side."""
    primary, secondary = pty.openpty()
    proc = subprocess.Popen(args, stdout=secondary if stdout_too else subprocess.DEVNULL, stderr=secondary,
                            stdin=subprocess.DEVNULL)
    os.close(secondary)
    seen = b""
    while True:
        try:
            chunk = os.read(primary, 4096)
        except OSError:                          # the process ended: the terminal's other side closed
            break
        if not chunk:
            break
        seen += chunk
    os.close(primary)
    return proc.wait(timeout=timeout), seen


def as_another_user(uid: int, gid: int, groups: list[int], work) -> bytes:
    """What ``work()`` returns (bytes) when a process of ``uid``, ``gid`` and supplementary ``groups`` runs
    it: a child forked here drops to them, runs it and writes its bytes to a pipe (``work`` must use
    sockets and os calls only: the child ends with _exit)."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.close(read_end)
            os.setgroups(groups)
            os.setgid(gid)
            os.setuid(uid)
            os.write(write_end, work())
            code = 0
        finally:
            os._exit(code)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as f:
        out = f.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    return out
