"""Saved weights: a warm start restores exactly what was learned, and refuses what does not fit."""
from __future__ import annotations

import io
import json
import os
import stat
import struct
import subprocess
import threading
import tracemalloc
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.model.trajectory import REF_WIDTH
from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.runtime.telemetry import TAU_CMD, read_telemetry
from rtctl.runtime.weights import check_save_path, load_weights, save_weights

from support import CONFIG, REPO, RTCTL

DEFAULT = CONFIG / "default.yaml"


def build(*overrides):
    parts = runner.build(load_run(DEFAULT, ["driver.backend=analytic", "loop.duration=0.25", *overrides]))
    return parts


def test_saved_weights_load_back_exactly(tmp_path):
    parts = build("controller.warm_start=all")
    runner.execute(parts, save_weights=str(tmp_path / "w.npz"))
    learned = parts.controller.state_dict()
    fresh = build("controller.warm_start=all").controller
    load_weights(tmp_path / "w.npz", fresh)
    restored = fresh.state_dict()
    assert restored.keys() == learned.keys()
    for key in learned:
        np.testing.assert_array_equal(restored[key], learned[key])


def test_loading_weights_keeps_dnbs_terms_and_restarts_its_integrators(tmp_path):
    parts = build()
    runner.execute(parts, save_weights=str(tmp_path / "w.npz"))
    learned = parts.controller
    fresh = build().controller
    initial = fresh.state_dict()
    load_weights(tmp_path / "w.npz", fresh)
    for bank in (fresh.alpha, fresh.u):
        for i in range(2):
            n = bank.L[i]
            constant = bank.E[i, :n].sum(axis=1) == 0
            source = learned.alpha if bank is fresh.alpha else learned.u
            np.testing.assert_array_equal(bank.W[i, :n][constant], bank.W0[i, :n][constant])
            np.testing.assert_array_equal(bank.W[i, :n][~constant], source.W[i, :n][~constant])
    assert not np.array_equal(fresh.state_dict()["joint0.w2"], initial["joint0.w2"])


def test_a_warm_start_computes_tick_0_from_the_saved_weights(tmp_path):
    runner.execute(build(), save_weights=str(tmp_path / "w.npz"))
    torques = {}
    for label, weights in (("cold", None), ("warm", str(tmp_path / "w.npz"))):
        parts = build(f"telemetry.path={tmp_path / label}.csv")
        summary = runner.execute(parts, load_weights=weights)
        assert summary["warm_start"] is (weights is not None)
        _, rows = read_telemetry(tmp_path / f"{label}.csv")
        torques[label] = rows[0, 1 + TAU_CMD]          # joint 1's command at tick 0
    parts = build()
    learned = parts.controller
    learned.warmup()
    load_weights(tmp_path / "w.npz", learned)
    tau, ref = np.zeros(2), np.zeros((2, REF_WIDTH))
    parts.trajectory.evaluate(0, ref)
    learned.step(np.zeros(2), np.zeros(2), ref, tau)     # tick 0: the arm at rest at 0
    assert torques["warm"] == tau[0]
    assert torques["warm"] != torques["cold"]


def test_weights_of_another_controller_type_are_refused(tmp_path):
    runner.execute(build(), save_weights=str(tmp_path / "w.npz"))
    pid = build(f"controller={REPO}/config/controllers/pid.yaml").controller
    with pytest.raises(ConfigError, match="weights of a dnbs controller for 2 joints"):
        load_weights(tmp_path / "w.npz", pid)


def test_a_missing_weights_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="w.npz: weights file not found"):
        load_weights(tmp_path / "w.npz", build().controller)


def test_a_file_that_is_not_weights_is_refused(tmp_path):
    (tmp_path / "w.npz").write_text("not an archive")
    with pytest.raises(ConfigError, match="not a weights file"):
        load_weights(tmp_path / "w.npz", build().controller)


def test_non_finite_weights_are_not_saved(tmp_path):
    ctl = build().controller
    ctl.u.W[0, 0] = np.nan
    with pytest.raises(RtctlError, match="not finite"):
        save_weights(tmp_path / "w.npz", ctl)
    assert not (tmp_path / "w.npz").exists()


# --- Damaged weights files: each refused with one ConfigError, in bounded time and memory ----------

DEADLINE = 120.0                 # s: a hang, not a speed (the VM is shared and noisy)
MEMORY = 32 << 20                # bytes traced while loading: a decompressed bomb would be GBs
GOOD_KEY = "joint0.w1"


class Saved(NamedTuple):
    path: Path                   # a weights file from a short real run
    state: dict                  # what that run's controller had learned


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> Saved:
    path = tmp_path_factory.mktemp("saved") / "w.npz"
    parts = build("controller.warm_start=all", "loop.duration=0.05")
    runner.execute(parts, save_weights=str(path))
    return Saved(path, parts.controller.state_dict())


@pytest.fixture(scope="module")
def fresh():
    """A controller that restores exactly what a file holds (warm_start: all restarts nothing)."""
    return build("controller.warm_start=all").controller


def attempt(path, controller) -> tuple[BaseException | None, int]:
    """(what load_weights raised or None, peak bytes traced); fails if it is still running after DEADLINE."""
    outcome = []

    def load():
        try:
            load_weights(path, controller)
        except BaseException as exc:      # noqa: BLE001 - the caller asserts which
            outcome.append(exc)
        else:
            outcome.append(None)
    tracemalloc.start()
    try:
        worker = threading.Thread(target=load, daemon=True)   # a daemon: a hang cannot keep pytest alive
        worker.start()
        worker.join(DEADLINE)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert not worker.is_alive(), f"load_weights({path}) still running after {DEADLINE} s"
    return outcome[0], peak


def refused(path, controller) -> str:
    """The one-line ConfigError message load_weights gives for ``path``; fails on anything else."""
    exc, peak = attempt(path, controller)
    assert isinstance(exc, ConfigError), f"{path}: {exc!r}"
    assert peak < MEMORY, f"{path}: {peak} bytes allocated while refusing it"
    message = str(exc)
    assert message.startswith(f"{path}: ") and "\n" not in message, message
    return message


def npy(array, version=None) -> bytes:
    out = io.BytesIO()
    np.lib.format.write_array(out, np.asanyarray(array), version=version, allow_pickle=True)
    return out.getvalue()


def members(path) -> dict[str, bytes]:
    """A weights file's members, name -> .npy bytes."""
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def write_zip(path, entries: dict[str, bytes], compression=zipfile.ZIP_STORED) -> Path:
    with zipfile.ZipFile(path, "w", compression) as archive:
        for name, data in entries.items():
            archive.writestr(name, data)
    return path


def meta(**changes) -> bytes:
    fields = {"controller": "dnbs", "robot": "arm_a", "n_joints": 2} | changes
    return npy(np.array(json.dumps({k: v for k, v in fields.items() if v is not None})))


def replaced(saved: Saved, path, name: str, data: bytes | None) -> Path:
    """The saved file with member ``name`` replaced by ``data`` (added if new, dropped if None)."""
    entries = members(saved.path) | {name: data}
    return write_zip(path, {k: v for k, v in entries.items() if v is not None})


def with_value(saved: Saved, path, key: str, change) -> Path:
    value = saved.state[key].copy()
    change(value)
    return replaced(saved, path, key + ".npy", npy(value))


def hand_zip(path, entries: list[tuple[str, bytes, int, int, int]], flags: int = 0) -> Path:
    """A zip written field by field: (name, payload as stored, method, crc, declared size) per member.
    zipfile would have to compress the gigabytes of a bomb to write it; this writes what it declares."""
    local, central = bytearray(), bytearray()
    for name, payload, method, crc, size in entries:
        raw = name.encode()
        central += struct.pack("<4s6H3L5H2L", b"PK\x01\x02", 20, 20, flags, method, 0, 0x21, crc,
                               len(payload), size, len(raw), 0, 0, 0, 0, 0, len(local)) + raw
        local += struct.pack("<4s5H3L2H", b"PK\x03\x04", 20, flags, method, 0, 0x21, crc,
                             len(payload), size, len(raw), 0) + raw + payload
    end = struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, len(entries), len(entries), len(central), len(local), 0)
    Path(path).write_bytes(bytes(local + central + end))
    return Path(path)


def deflated_zeros(mib: int) -> bytes:
    """A raw deflate stream of ``mib`` MiB of zero bytes, without compressing them all: after a
    full flush every further MiB of zeros compresses to the same bytes."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = c.compress(bytes(1 << 20)) + c.flush(zlib.Z_FULL_FLUSH)
    return block * mib + c.flush()


def zip_bomb(saved: Saved, path, mib: int, declared: int | None = None) -> Path:
    """A valid __meta__, then joint0.P2 deflated from ``mib`` MiB of zeros, declared as ``declared`` bytes
    (default: its true size).  The CRC is left 0: zipfile checks it only after decompressing it all."""
    stream = deflated_zeros(mib)
    meta_bytes = members(saved.path)["__meta__.npy"]
    return hand_zip(path, [("__meta__.npy", meta_bytes, zipfile.ZIP_STORED, zlib.crc32(meta_bytes), len(meta_bytes)),
                           ("joint0.P2.npy", stream, zipfile.ZIP_DEFLATED, 0,
                            (mib << 20) if declared is None else declared)])


def crc_damaged(saved: Saved, path) -> Path:
    """The saved file with one byte of joint0.w1's float data flipped: a valid .npy, a wrong CRC."""
    data = bytearray(saved.path.read_bytes())
    with zipfile.ZipFile(saved.path) as archive:
        info = archive.getinfo(GOOD_KEY + ".npy")
    name_len, extra_len = struct.unpack_from("<2H", data, info.header_offset + 26)
    data[info.header_offset + 30 + name_len + extra_len + info.compress_size - 3] ^= 0x10
    Path(path).write_bytes(bytes(data))
    return Path(path)


def version_3(saved: Saved, path) -> Path:
    body = npy(saved.state[GOOD_KEY], version=(2, 0))
    return replaced(saved, path, GOOD_KEY + ".npy", b"\x93NUMPY\x03" + body[7:])


def lying_header(saved: Saved, path, header: str) -> Path:
    """joint0.w1 with its .npy header replaced by ``header`` (data unchanged)."""
    body = npy(saved.state[GOOD_KEY])
    text = (header + " " * 200)[:118] + "\n"
    forged = body[:8] + struct.pack("<H", len(text)) + text.encode() + body[128:]
    return replaced(saved, path, GOOD_KEY + ".npy", forged)


def duplicated(saved: Saved, path) -> Path:
    entries = members(saved.path)
    with warnings.catch_warnings(), zipfile.ZipFile(path, "w") as archive:
        warnings.simplefilter("ignore")           # zipfile warns of the duplicate name it writes
        for name, data in [*entries.items(), (GOOD_KEY + ".npy", entries[GOOD_KEY + ".npy"])]:
            archive.writestr(name, data)
    return Path(path)


def encrypted(saved: Saved, path) -> Path:
    entries = [(name, data, zipfile.ZIP_STORED, zlib.crc32(data), len(data))
               for name, data in members(saved.path).items()]
    return hand_zip(path, entries, flags=0x1)


def fifo(saved: Saved, path) -> Path:
    os.mkfifo(path)
    return Path(path)


def directory(saved: Saved, path) -> Path:
    Path(path).mkdir()
    return Path(path)


def link_to_fifo(saved: Saved, path) -> Path:
    os.mkfifo(str(path) + ".fifo")
    os.symlink(str(path) + ".fifo", path)
    return Path(path)


DAMAGED = {
    "empty": lambda s, p: (p.write_bytes(b""), p)[1],
    "truncated": lambda s, p: (p.write_bytes(s.path.read_bytes()[: s.path.stat().st_size // 2]), p)[1],
    "crc damaged": crc_damaged,
    "text": lambda s, p: (p.write_text("not an archive"), p)[1],
    "bare .npy": lambda s, p: (p.write_bytes(npy(s.state[GOOD_KEY])), p)[1],
    "a zip of something else": lambda s, p: write_zip(p, {"notes.txt": b"hello"}),
    "no __meta__": lambda s, p: replaced(s, p, "__meta__.npy", None),
    "__meta__ not JSON": lambda s, p: replaced(s, p, "__meta__.npy", npy(np.array("{controller: dnbs"))),
    "__meta__ a JSON list": lambda s, p: replaced(s, p, "__meta__.npy", npy(np.array("[1, 2]"))),
    "__meta__ a number array": lambda s, p: replaced(s, p, "__meta__.npy", npy(np.array(3.0))),
    "__meta__ nested too deep": lambda s, p: replaced(s, p, "__meta__.npy", npy(np.array("[" * 3000))),
    "__meta__ without robot": lambda s, p: replaced(s, p, "__meta__.npy", meta(robot=None)),
    "__meta__ without controller": lambda s, p: replaced(s, p, "__meta__.npy", meta(controller=None)),
    "__meta__ n_joints a string": lambda s, p: replaced(s, p, "__meta__.npy", meta(n_joints="2")),
    "__meta__ n_joints true": lambda s, p: replaced(s, p, "__meta__.npy", meta(n_joints=True)),
    "__meta__ too large": lambda s, p: replaced(s, p, "__meta__.npy", npy(np.array("x" * 10_000))),
    "string array": lambda s, p: replaced(s, p, GOOD_KEY + ".npy", npy(np.array(["a", "b", "c"]))),
    "object array": lambda s, p: replaced(s, p, GOOD_KEY + ".npy", npy(np.array([1.0, None, {}], dtype=object))),
    "complex array": lambda s, p: replaced(s, p, GOOD_KEY + ".npy", npy(s.state[GOOD_KEY].astype(complex))),
    "bool array": lambda s, p: replaced(s, p, GOOD_KEY + ".npy", npy(s.state[GOOD_KEY] > 0)),
    "int weights": lambda s, p: replaced(s, p, GOOD_KEY + ".npy", npy(s.state[GOOD_KEY].astype(np.int64))),
    "float term set": lambda s, p: replaced(s, p, "joint0.E1.npy", npy(s.state["joint0.E1"].astype(float))),
    "structured array": lambda s, p: replaced(s, p, GOOD_KEY + ".npy", npy(np.zeros(3, dtype=[("a", "<f8")]))),
    "longdouble array": lambda s, p: replaced(s, p, GOOD_KEY + ".npy", npy(s.state[GOOD_KEY].astype(np.longdouble))),
    "wrong shape": lambda s, p: replaced(s, p, GOOD_KEY + ".npy", npy(np.zeros(4))),
    "header shape larger than its data": lambda s, p: lying_header(
        s, p, "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000,), }"),
    "header negative shape": lambda s, p: lying_header(
        s, p, "{'descr': '<f8', 'fortran_order': False, 'shape': (-3,), }"),
    "header not a dict": lambda s, p: lying_header(s, p, "[1, 2, 3]"),
    "header code": lambda s, p: lying_header(s, p, "__import__('os').system('true')"),
    "header brackets unbalanced": lambda s, p: lying_header(s, p, "{'descr': [(" * 8),
    "header an unhashable key": lambda s, p: lying_header(s, p, "{[]: 1}"),
    "header indented oddly": lambda s, p: lying_header(s, p, "1\n    2\n  3"),
    "header that warns as Python": lambda s, p: lying_header(s, p, "{'shape': 1if 2}"),
    ".npy version 3": version_3,
    "missing weights": lambda s, p: replaced(s, p, "joint1.P2.npy", None),
    "unexpected entry": lambda s, p: replaced(s, p, "extra.npy", npy(np.zeros(3))),
    "entry that is not .npy": lambda s, p: replaced(s, p, "README", b"weights"),
    "entry twice": duplicated,
    "encrypted entries": encrypted,
    "lzma entries": lambda s, p: write_zip(p, members(s.path), zipfile.ZIP_LZMA),
    "another term set": lambda s, p: with_value(s, p, "joint0.E2", lambda v: v.__setitem__((1, 0), 3)),
    "NaN weights": lambda s, p: with_value(s, p, "joint1.w2", lambda v: v.__setitem__(-1, np.nan)),
    "infinite covariance": lambda s, p: with_value(s, p, "joint0.P1", lambda v: v.__setitem__((0, 0), np.inf)),
    "NaN memory": lambda s, p: with_value(s, p, "joint1.m1", lambda v: v.__setitem__(0, np.nan)),
    "zip bomb of GBs": lambda s, p: zip_bomb(s, p, 3 << 10),
    "zip bomb within a file's size": lambda s, p: zip_bomb(s, p, 200),
    "zip bomb under a false size": lambda s, p: zip_bomb(s, p, 200, declared=1000),
    "a FIFO": fifo,
    "a link to a FIFO": link_to_fifo,
    "a directory": directory,
    "a device": lambda s, p: Path("/dev/zero"),
}


@pytest.mark.parametrize("kind", DAMAGED)
def test_a_damaged_weights_file_is_refused_with_one_config_error(kind, saved, fresh, tmp_path):
    refused(DAMAGED[kind](saved, tmp_path / "w.npz"), fresh)


def test_the_zip_bomb_is_small_on_disk_and_gigabytes_unpacked(saved, tmp_path):
    """What the bomb case refuses is one: 3 MB that declare 3 GiB."""
    path = zip_bomb(saved, tmp_path / "w.npz", 3 << 10)
    assert path.stat().st_size < 4 << 20
    with zipfile.ZipFile(path) as archive:
        assert archive.getinfo("joint0.P2.npy").file_size == 3 << 30


def test_a_refused_file_leaves_the_controller_as_it_was(saved, tmp_path):
    ctl = build("controller.warm_start=all").controller
    before = ctl.state_dict()
    refused(DAMAGED["NaN weights"](saved, tmp_path / "w.npz"), ctl)    # NaN in the last array read
    after = ctl.state_dict()
    for key in before:
        np.testing.assert_array_equal(after[key], before[key])


def test_nan_weights_are_refused_naming_the_entry(saved, fresh, tmp_path):
    path = DAMAGED["NaN weights"](saved, tmp_path / "w.npz")
    assert refused(path, fresh) == f"{path}: joint1.w2 holds NaN or infinite values"


def test_a_zip_bomb_is_refused_from_the_zip_directory(saved, fresh, tmp_path):
    path = zip_bomb(saved, tmp_path / "w.npz", 200)
    assert "joint0.P2 unpacks to 209715200 bytes" in refused(path, fresh)


def test_weights_of_another_robot_are_refused_naming_both(tmp_path):
    pelican = build(f"robot={CONFIG}/robots/pelican.yaml").controller
    save_weights(tmp_path / "w.npz", pelican)
    message = refused(tmp_path / "w.npz", build().controller)
    assert message.endswith("weights learned on the robot pelican; this run's robot is arm_a")


def test_a_good_file_still_loads_exactly(saved, fresh):
    exc, _ = attempt(saved.path, fresh)
    assert exc is None
    restored = fresh.state_dict()
    assert restored.keys() == saved.state.keys()
    for key in saved.state:
        np.testing.assert_array_equal(restored[key], saved.state[key])


def test_a_compressed_file_with_big_endian_weights_loads_exactly(saved, fresh, tmp_path):
    """np.savez_compressed (deflated members) and another byte order are still the same weights."""
    entries = members(saved.path) | {GOOD_KEY + ".npy": npy(saved.state[GOOD_KEY].astype(">f8"))}
    path = write_zip(tmp_path / "w.npz", entries, zipfile.ZIP_DEFLATED)
    fresh.reset()
    load_weights(path, fresh)
    np.testing.assert_array_equal(fresh.state_dict()[GOOD_KEY], saved.state[GOOD_KEY])


def test_a_file_without_the_optional_entries_loads(saved, fresh, tmp_path):
    """Files from before m and E were kept: m restarts at zero, E is this profile's."""
    entries = {k: v for k, v in members(saved.path).items() if ".m" not in k and ".E" not in k}
    load_weights(write_zip(tmp_path / "w.npz", entries), fresh)
    np.testing.assert_array_equal(fresh.state_dict()["joint0.m1"], np.zeros(2))
    np.testing.assert_array_equal(fresh.state_dict()["joint0.w2"], saved.state["joint0.w2"])


def test_a_pid_file_without_its_integral_is_refused(tmp_path):
    """PID's load_state checks nothing itself: load_weights checks every controller's keys."""
    pid = build(f"controller={CONFIG}/controllers/pid.yaml").controller
    save_weights(tmp_path / "w.npz", pid)
    replaced(Saved(tmp_path / "w.npz", {}), tmp_path / "bad.npz", "integral.npy", None)
    assert refused(tmp_path / "bad.npz", pid).endswith("integral missing from the weights of a pid controller")


def test_dnbs_load_state_refuses_nan_on_its_own(saved, fresh):
    """For a caller that does not come through load_weights."""
    state = dict(saved.state) | {"joint0.P2": np.full_like(saved.state["joint0.P2"], np.nan)}
    with pytest.raises(ConfigError, match="joint0.P2 holds NaN or infinite values"):
        fresh.load_state(state)


Damage = st.one_of(
    st.tuples(st.just("truncate"), st.integers(0, 1 << 16)),
    st.tuples(st.just("flip"),
              st.lists(st.tuples(st.integers(0, 1 << 16), st.integers(1, 255)), min_size=1, max_size=8)),
    st.tuples(st.just("insert"), st.integers(0, 1 << 16), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("overwrite"), st.integers(0, 1 << 16), st.binary(min_size=1, max_size=64)),
)


def damage(data: bytes, how) -> bytes:
    kind, *args = how
    if kind == "truncate":
        return data[: args[0] % len(data)]
    out = bytearray(data)
    if kind == "flip":
        for offset, mask in args[0]:
            out[offset % len(out)] ^= mask
    elif kind == "insert":
        out[args[0] % len(out):args[0] % len(out)] = args[1]
    else:
        out[args[0] % len(out):args[0] % len(out) + len(args[1])] = args[1]
    return bytes(out)


@settings(max_examples=300, deadline=None)
@given(how=Damage)
def test_a_damaged_copy_of_a_real_file_is_refused_or_loads_what_was_saved(saved, fresh, tmp_path_factory, how):
    """Whatever a byte flip, cut or splice does, load_weights either raises a ConfigError and changes
    nothing, or (a flip in a field nothing reads, a timestamp) restores exactly what was saved."""
    path = tmp_path_factory.getbasetemp() / "hypothesis-w.npz"
    path.write_bytes(damage(saved.path.read_bytes(), how))
    fresh.reset()
    before = fresh.state_dict()
    exc, peak = attempt(path, fresh)
    assert exc is None or isinstance(exc, ConfigError), repr(exc)
    assert peak < MEMORY
    expected = before if exc is not None else saved.state
    for key, value in fresh.state_dict().items():
        np.testing.assert_array_equal(value, expected[key])


@settings(max_examples=300, deadline=None)
@given(header=st.text(alphabet="()[]{}:,'\"<>|=0123456789.-+eEfiuUOSVLTrue Falsdcptoh_\n\t\\", max_size=110))
def test_a_forged_npy_header_is_refused_or_read_as_an_array(saved, fresh, tmp_path_factory, header):
    """numpy parses the header as a Python literal: whatever text it is, a ConfigError or a load."""
    path = lying_header(saved, tmp_path_factory.getbasetemp() / "hypothesis-header.npz", header)
    exc, _ = attempt(path, fresh)
    assert exc is None or isinstance(exc, ConfigError), repr(exc)


@pytest.mark.parametrize("kind", ["NaN weights", "a FIFO", "header that warns as Python"])
def test_a_run_with_damaged_weights_exits_2_before_a_tick(kind, saved, tmp_path):
    path = DAMAGED[kind](saved, tmp_path / "w.npz")
    telemetry = tmp_path / "tel.csv"
    result = subprocess.run([*RTCTL, "run", "--duration", "0.05", "--set", "driver.backend=analytic",
                             "--telemetry", str(telemetry), "--load-weights", str(path)],
                            cwd=tmp_path, capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [result.stderr.strip()], result.stderr
    assert result.stderr.startswith(f"rtctl: error: {path}: ")
    assert not telemetry.exists() or len(read_telemetry(telemetry)[1]) == 0


# --- check_save_path ----------------------------------------------------------------------------

def test_a_new_file_in_a_writable_folder_can_be_saved_and_the_check_leaves_nothing(tmp_path):
    check_save_path(tmp_path / "w.npz")
    assert list(tmp_path.iterdir()) == []


def test_an_existing_weights_file_can_be_saved_over(saved):
    check_save_path(saved.path)


UNUSABLE = {
    "missing folder": (lambda tmp: tmp / "no" / "w.npz", "the folder"),
    "a directory": (lambda tmp: tmp, "is a directory"),
    "a FIFO": (lambda tmp: (os.mkfifo(tmp / "w.npz"), tmp / "w.npz")[1], "is a FIFO"),
    "a device": (lambda tmp: Path("/dev/null"), "is a character device"),
    "under a file": (lambda tmp: ((tmp / "f").write_text(""), tmp / "f" / "w.npz")[1], "cannot be used"),
    "a trailing separator": (lambda tmp: str(tmp / "new") + os.sep, "names a folder"),
}


@pytest.mark.parametrize("case", UNUSABLE)
def test_an_unusable_save_path_is_refused(case, tmp_path):
    make, fragment = UNUSABLE[case]
    path = make(tmp_path)
    with pytest.raises(ConfigError, match=f"^{path}: ") as info:
        check_save_path(path)
    assert fragment in str(info.value)


def test_a_folder_that_takes_no_new_file_is_refused_even_for_root():
    """/proc: os.access says root may write there; creating the probe file says otherwise."""
    with pytest.raises(ConfigError, match="^/proc/w.npz: .*folder /proc"):
        check_save_path("/proc/w.npz")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes in a read-only folder; the /proc test covers root")
def test_a_read_only_folder_is_refused(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        with pytest.raises(ConfigError, match="is not writable"):
            check_save_path(folder / "w.npz")
    finally:
        folder.chmod(stat.S_IRWXU)
