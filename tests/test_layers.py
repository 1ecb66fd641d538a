"""The layers (rtctl/__init__.py, pyproject.toml's import-linter contracts) and what the product path loads.

- A real ``rtctl run`` on can_servo against ``rtctl emulate`` in another process loads neither
  pymunk nor an emulator nor the simulated physics: the product path stands without them.
- No module imports another's private (underscored) names.
- Every udp_multicast bus of the shipped run files is on an interface-local group.
- The import-linter contracts hold for the installed package (where grimp can see it whole).
"""
from __future__ import annotations

import ast
import importlib.util
import itertools
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from can.interfaces.udp_multicast import UdpMulticastBus

import support
from support import CONFIG, REPO, RTCTL, check_local_channel

CAN_UDP = CONFIG / "can_udp.yaml"
_unique = itertools.count()


def udp_port() -> int:
    """A port of this test's own (every udp_multicast bus on a port hears every other)."""
    return 35000 + (os.getpid() * 11 + next(_unique)) % 8000


def _emulate(port: int) -> subprocess.Popen:
    """``rtctl emulate config/can_udp.yaml`` in a process of its own, once it says it is serving."""
    proc = subprocess.Popen([*RTCTL, "emulate", str(CAN_UDP), "--set", f"driver.bus.port={port}"],
                            cwd=REPO, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    if "emulating 2 CiA 402 drives" not in line:
        proc.kill()
        raise AssertionError(line + proc.stderr.read())
    return proc


# ---------------------------------------------------------------------------- the product path
PRODUCT_RUN = """
import json, sys
from rtctl.cli import main
code = main(sys.argv[1:])
loaded = sorted(m for m in sys.modules
                if m == 'pymunk' or m.startswith(('pymunk.', 'rtctl.emulators', 'rtctl.drivers.sim')))
print(json.dumps({"loaded": loaded, "can_servo": 'rtctl.drivers.can.cia402.master' in sys.modules,
                  "rtctl": sys.modules['rtctl'].__file__}))
sys.exit(code)
"""


def test_a_can_servo_run_loads_no_pymunk_no_emulator_and_no_simulated_physics(tmp_path):
    """The daemon on real drives must not need the simulation's engines: a real run through the
    bus, in a fresh interpreter (cwd outside the checkout, so the installed rtctl is the one loaded)."""
    check_local_channel(yaml.safe_load(CAN_UDP.read_text())["driver"]["bus"]["channel"])   # the emulator is
    port = udp_port()                                                                        # outside the guard
    emulator = _emulate(port)
    try:
        run = subprocess.run([sys.executable, "-c", PRODUCT_RUN, "run", str(CAN_UDP), "--duration", "0.3",
                              "--set", f"driver.bus.port={port}"],
                             cwd=tmp_path, capture_output=True, text=True, timeout=180)
    finally:
        emulator.send_signal(signal.SIGTERM)
        _, err = emulator.communicate(timeout=30)
    assert run.returncode == 0, run.stdout + run.stderr
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["can_servo"], report                  # the run did go through the CiA 402 master
    assert not Path(report["rtctl"]).is_relative_to(tmp_path)
    assert report["loaded"] == [], report["loaded"]
    assert emulator.returncode == 0, err


# ---------------------------------------------------------------------------- private names
def _module_name(path: Path) -> str:
    """The import name of a source file of the checkout (drivers/ installs as rtctl.drivers)."""
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "drivers":
        parts = ["rtctl", *parts]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_ours(module: str | None) -> bool:
    return module is not None and (module == "rtctl" or module.startswith("rtctl.") or module == "drivers"
                                   or module.startswith("drivers."))


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def private_uses(path: Path, source: str | None = None) -> list[str]:
    """``from <ours> import _name``, and ``m._name`` for a module ``m`` of ours bound by an import
    (``source``: the text to check instead of the file's)."""
    tree = ast.parse(path.read_text() if source is None else source, str(path))
    here = _module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found, modules = [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            module = node.module
            if node.level:                                  # relative: resolved against this package
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            if not _is_ours(module) or module == "__future__":
                continue
            for alias in node.names:
                if _private(alias.name):
                    found.append(f"{path.relative_to(REPO)}:{node.lineno}: from {module} import {alias.name}")
                elif _is_module(f"{module}.{alias.name}"):
                    modules[alias.asname or alias.name] = f"{module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if _is_ours(alias.name) and alias.asname:
                    modules[alias.asname] = alias.name
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            target = node.value
            dotted = []
            while isinstance(target, ast.Attribute):
                dotted.insert(0, target.attr)
                target = target.value
            if isinstance(target, ast.Name):
                name = ".".join([target.id, *dotted])
                if name in modules or (_is_ours(name) and target.id in ("rtctl", "drivers")):
                    found.append(f"{path.relative_to(REPO)}:{node.lineno}: {name}.{node.attr}")
    return found


def test_no_module_uses_another_modules_private_names():
    """A leading underscore says "not part of this module's interface": reaching for one from
    another module ties the two together behind the layers' back (tests may; the package may not)."""
    files = [p for folder in ("rtctl", "drivers", "benchmarks") for p in sorted((REPO / folder).rglob("*.py"))]
    assert len(files) > 40
    found = [use for p in files for use in private_uses(p)]
    assert found == [], "\n".join(found)


def test_the_private_name_check_finds_both_forms():
    """The check above on a module written to break it, so that it cannot pass by finding nothing."""
    source = ("from __future__ import annotations\n"
              "from rtctl.model.schema import _float_hint, param\n"
              "from rtctl.runtime import loop\n"
              "import rtctl.drivers.base as base\n"
              "x = loop._record, base._clamp, loop.Loop, __name__\n")
    found = private_uses(REPO / "rtctl" / "model" / "robot.py", source)    # as if robot.py said so
    assert [f.split(": ", 1)[1] for f in found] == ["from rtctl.model.schema import _float_hint",
                                                    "loop._record", "base._clamp"]


# ---------------------------------------------------------------------------- udp_multicast groups
def _udp_buses(tree, where: str):
    if isinstance(tree, dict):
        if tree.get("interface") == "udp_multicast":
            yield where, tree
        for key, value in tree.items():
            yield from _udp_buses(value, f"{where}.{key}")
    elif isinstance(tree, list):
        for i, value in enumerate(tree):
            yield from _udp_buses(value, f"{where}.{i}")


def test_every_shipped_udp_multicast_bus_is_on_an_interface_local_group(monkeypatch):
    """On these machines an IPv4 group, or an IPv6 group wider than interface-local (ff02::,
    python-can's default ff15::, ...), routes out of the network card: every frame of a demo or a
    test would reach every host on the segment.  The shipped files are run on such machines, so
    the check is made as outside a private network namespace even when this test runs in one."""
    monkeypatch.setattr(support, "in_private_network_namespace", lambda: False)
    buses = []
    for path in sorted(CONFIG.rglob("*.yaml")):
        for where, bus in _udp_buses(yaml.safe_load(path.read_text()), path.relative_to(REPO).as_posix()):
            buses.append(where)
            check_local_channel(bus.get("channel", UdpMulticastBus.DEFAULT_GROUP_IPv6))
    assert "config/can_udp.yaml.driver.bus" in buses, buses


def test_the_group_check_refuses_groups_that_leave_the_machine(monkeypatch):
    monkeypatch.setattr(support, "in_private_network_namespace", lambda: False)
    check_local_channel(support.LOCAL_GROUP)
    for group in ("239.74.163.2", "ff02::1", UdpMulticastBus.DEFAULT_GROUP_IPv6, "ff05::7279", "vcan0"):
        with pytest.raises(AssertionError):
            check_local_channel(group)


# ---------------------------------------------------------------------------- import-linter
def test_the_import_linter_contracts_hold_for_the_installed_package(tmp_path):
    """``lint-imports`` with pyproject.toml's contracts, from outside the checkout (it must see the
    installed rtctl, whose rtctl.drivers comes from drivers/)."""
    if importlib.util.find_spec("importlinter") is None:
        pytest.skip("import-linter is not installed (pip install '.[test]')")
    import rtctl
    import rtctl.drivers
    package = Path(rtctl.__file__).resolve().parent
    if not Path(rtctl.drivers.__file__).resolve().is_relative_to(package):
        pytest.skip(f"rtctl is an editable install: rtctl.drivers is {rtctl.drivers.__file__}, outside "
                    f"{package}, where grimp does not look; a non-editable install (.ci/run) checks it")
    # the lint-imports command, run by this Python (so that it analyses the rtctl this test imported)
    lint = ("import sys; from importlinter.cli import lint_imports_command; sys.argv[0] = 'lint-imports'; "
            "sys.exit(lint_imports_command())")
    result = subprocess.run([sys.executable, "-c", lint, "--no-cache", str(REPO / "pyproject.toml")], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout, result.stdout
