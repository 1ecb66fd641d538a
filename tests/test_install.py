"""rtctl from a wheel, in a fresh virtual environment, used from a directory outside the checkout.

The wheel is built from a copy of the checkout's sources (so that the build's ``build/`` and
``*.egg-info`` do not land in the working tree), installed with ``--no-deps`` into a new venv,
whose dependencies are this environment's: a ``.pth`` file in the new venv's site-packages
appends this environment's site-packages to its ``sys.path``.  The new venv's own site-packages
comes first, so it imports its own rtctl (asserted), never this environment's (an editable
install's finder is a ``.pth`` hook, which a directory named in another ``.pth`` does not run).
Every command runs in a directory of its own, where no ``config/`` or ``rtctl/`` folder can
stand in for the installed ones.
"""
from __future__ import annotations

import importlib.metadata
import importlib.util
import itertools
import json
import os
import re
import shutil
import site
import subprocess
import sys
import sysconfig
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from support import REPO, check_local_channel

_unique = itertools.count()


def _version(name: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in re.findall(r"\d+", importlib.metadata.version(name))[:3])
    except importlib.metadata.PackageNotFoundError:
        return ()


def can_build_here() -> bool:
    """This environment meets the build requirement (setuptools >= 68, pyproject.toml) and can make
    wheels (setuptools >= 70.1 has bdist_wheel; older ones need the wheel package)."""
    setuptools = _version("setuptools")
    return setuptools >= (68,) and (setuptools >= (70, 1) or importlib.util.find_spec("wheel") is not None)


def run(cmd: list[str], cwd: Path, env: dict, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def ok(result: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert result.returncode == 0, f"{result.args} exited {result.returncode}\n{result.stdout}\n{result.stderr}"
    return result


@dataclass
class Fresh:
    wheel: Path
    venv: Path
    python: Path
    rtctl: Path
    elsewhere: Path               # the working directory of every command: outside the checkout
    env: dict

    def __call__(self, *cmd, timeout: float = 120) -> subprocess.CompletedProcess:
        return ok(run(list(cmd), self.elsewhere, self.env, timeout))


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> Fresh:
    top = tmp_path_factory.mktemp("install")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
    source = top / "source"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(
        ".git", "build", "*.egg-info", "__pycache__", ".hypothesis", ".ruff_cache", ".pytest_cache", ".venv", "out"))
    wheels = top / "wheels"
    # without isolation when this environment can build (as asked of CI); else pip fetches the build
    # requirement into an isolated build environment, as `pip install .` does
    isolation = ["--no-build-isolation"] if can_build_here() else []
    ok(run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", *isolation, "-w", wheels, source],
           top, env, timeout=300))
    wheel, = wheels.glob("rtctl-*.whl")

    venv = top / "venv"
    made = run([sys.executable, "-m", "venv", "--without-pip", venv], top, env)
    if made.returncode != 0:
        pytest.skip(f"cannot create a virtual environment here: {made.stderr.strip()}")
    bin_dir = venv / ("Scripts" if os.name == "nt" else "bin")
    python = bin_dir / Path(sys.executable).name
    if not python.exists():
        python = bin_dir / "python"
    # this environment's pip installs into the new venv (pip >= 22.3: --python); before the .pth
    # below exists, so that pip sees no rtctl already installed there
    ok(run([sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--no-deps", "--no-index", wheel],
           top, env, timeout=300))
    purelib = Path(ok(run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          top, env)).stdout.strip())
    ours = dict.fromkeys(p for p in [*site.getsitepackages(), sysconfig.get_paths()["purelib"],
                                     sysconfig.get_paths()["platlib"]] if Path(p).is_dir())
    (purelib / "zz_rtctl_test_dependencies.pth").write_text("".join(f"{p}\n" for p in ours))

    elsewhere = top / "elsewhere"
    elsewhere.mkdir()
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    return Fresh(wheel, venv, python, bin_dir / "rtctl", elsewhere, env)


def inside(path: str | Path, folder: Path) -> bool:
    return Path(path).resolve().is_relative_to(folder.resolve())


def test_the_wheel_holds_rtctl_and_its_metadata_and_nothing_at_the_top_beside(fresh):
    """drivers/ and config/ install as rtctl.drivers and rtctl.bundled_config (pyproject.toml):
    nothing generic such as a top-level ``drivers`` package lands in site-packages."""
    names = zipfile.ZipFile(fresh.wheel).namelist()
    name, version = fresh.wheel.name.split("-")[:2]
    assert {n.split("/")[0] for n in names} == {"rtctl", f"{name}-{version}.dist-info"}
    assert not [n for n in names if n.startswith(("drivers/", "config/"))]
    for expected in ("rtctl/drivers/__init__.py", "rtctl/drivers/base.py", "rtctl/drivers/can/cia402/master.py",
                     "rtctl/drivers/sim/pymunk_arm.py", "rtctl/bundled_config/default.yaml",
                     "rtctl/bundled_config/can_udp.yaml", "rtctl/bundled_config/robots/arm_a.yaml"):
        assert expected in names, expected


def test_the_fresh_environment_imports_its_own_rtctl_and_this_ones_dependencies(fresh):
    where = json.loads(fresh(fresh.python, "-c", "import json, numpy, rtctl, rtctl.drivers; "
                             "print(json.dumps([rtctl.__file__, rtctl.drivers.__file__, numpy.__file__]))").stdout)
    rtctl_file, drivers_file, numpy_file = where
    assert inside(rtctl_file, fresh.venv), rtctl_file
    assert inside(drivers_file, Path(rtctl_file).parent), drivers_file
    assert not inside(numpy_file, fresh.venv), numpy_file     # a dependency, seen through the .pth


def test_rtctl_help(fresh):
    out = fresh(fresh.rtctl, "--help").stdout
    assert "run" in out and "emulate" in out
    if "--version" in out:                    # not every version has it
        shown = fresh(fresh.rtctl, "--version")
        assert fresh.wheel.name.split("-")[1] in shown.stdout + shown.stderr


def test_rtctl_run_uses_the_installed_default_config(fresh):
    result = fresh(fresh.rtctl, "run", "--duration", "1", timeout=240)
    first = result.stdout.splitlines()[0]
    assert first.startswith("rtctl run "), result.stdout
    assert inside(first.removeprefix("rtctl run "), fresh.venv), first


def test_rtctl_check_of_the_installed_default_config(fresh):
    path = fresh(fresh.python, "-c", "from rtctl.runtime.config import default_config_path; "
                 "print(default_config_path())").stdout.strip()
    assert inside(path, fresh.venv) and Path(path).name == "default.yaml", path
    out = fresh(fresh.rtctl, "check", path).stdout
    assert f"{path}: ok" in out, out


def test_rtctl_emulate_help(fresh):
    assert "usage: rtctl emulate" in fresh(fresh.rtctl, "emulate", "--help").stdout


def test_the_can_benchmark_runs_on_the_installed_package(fresh):
    """benchmarks/ is not installed: the checkout's script, run by the fresh venv's Python, starts the
    installed ``rtctl emulate`` on the installed can_udp.yaml (outside this suite's bus guard, so
    its group is checked here) and exits 1 only on a fault."""
    installed = fresh(fresh.python, "-c", "from importlib import resources; "
                      "print(resources.files('rtctl.bundled_config') / 'can_udp.yaml')").stdout.strip()
    assert inside(installed, fresh.venv)
    check_local_channel(yaml.safe_load(Path(installed).read_text())["driver"]["bus"]["channel"])
    port = 27000 + (os.getpid() * 13 + next(_unique)) % 8000
    out = fresh(fresh.python, REPO / "benchmarks" / "can_cycle.py", "--seconds", "1", "--simulated",
                "--port", port, timeout=240).stdout
    assert "CAN cycle at 400 Hz" in out and "faults none" in out, out
