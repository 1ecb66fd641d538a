"""A controller's learned memory on disk: ``--save-weights`` and ``--load-weights``.

The file is a NumPy ``.npz`` archive (a zip of ``.npy`` members) of the
controller's :meth:`state_dict` arrays (for DNBS: every joint's w, P, m and
the term sets E) plus a ``__meta__`` entry, a JSON object naming the
controller type, the robot and the joint count, so that weights learned on
one arm are not silently loaded into another.  Writes are atomic: a file is
complete or absent.

A weights file comes from outside the process, so :func:`load_weights`
trusts nothing in it: before the drives are opened it refuses, with one
ConfigError ``PATH: problem``, anything but a regular file (a FIFO would
block the open, a device never ends), a file or a member larger than this
controller's state can take (checked on the zip directory, before anything
is decompressed: a zip bomb is refused unread), compressions other than
np.savez's (stored, deflated), a missing or malformed ``__meta__``, another
controller, joint count or robot, unexpected or missing entries, shapes and
dtypes other than the state's (float, and DNBS's int term sets ``.E``), and
NaN or infinite values.  Nothing in the controller changes unless the whole
file passes.

The robot is compared by name (the robot file's ``name``), not by its link
parameters: DNBS is model-free and its weights stand for the arm it learned
on; a remeasured mass or friction, or a payload, is what an adaptive warm
start should absorb, and the joint count and term sets are checked anyway.
"""
from __future__ import annotations

import io
import json
import os
import stat
import tempfile
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np

from rtctl.control.base import Controller
from rtctl.model.errors import ConfigError, RtctlError

META = "__meta__"
HEADER_MAX = 4096          # bytes of an .npy header; np.save writes 128 for these arrays
ITEM_MAX = 8               # bytes per element: float64 or int64 at most
META_MAX = 16 * 1024       # bytes of the __meta__ member (a few dozen characters, 4 bytes each)
ENTRY_OVERHEAD = 512       # zip bytes per member besides its data: local and central headers, zip64 extras
FILE_FLOOR = 1 << 20       # bytes a weights file may have whatever the state: far below harm, above any real file
# What zipfile and numpy's .npy header parser raise on malformed bytes (ConfigError is none of these).
MALFORMED = (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, ValueError, zlib.error,
             NotImplementedError)


def _meta(controller: Controller) -> dict:
    return {"controller": controller.name, "robot": controller.robot.name, "n_joints": controller.n_joints}


def save_weights(path: str | os.PathLike, controller: Controller) -> None:
    """Store the controller's memory; refuses a memory that is not finite."""
    if not controller.is_finite():
        raise RtctlError(f"{path}: weights not saved: the controller's state is not finite")
    state = controller.state_dict()
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=".rtctl-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **state, **{META: np.array(json.dumps(_meta(controller)))})
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def check_save_path(path: str | os.PathLike) -> None:
    """Refuse, at the start of a run, a ``--save-weights`` PATH that its end could not write.

    Raises ConfigError ``PATH: problem`` if PATH is an existing directory, FIFO,
    device or socket, ends in a separator, or its folder is missing, not a
    folder or not writable.  Leaves nothing behind: os.access answers yes to
    root for almost any folder (/proc refuses new files all the same), so a
    temporary file is created in the folder and removed again.
    """
    if os.fspath(path).endswith(os.sep):
        raise ConfigError(f"{path}: names a folder; --save-weights needs the path of a file")
    existing = _stat(path, "--save-weights")
    if existing is not None and not stat.S_ISREG(existing.st_mode):
        raise ConfigError(f"{path}: {_kind(existing.st_mode)}; --save-weights needs the path of a file")
    folder = Path(path).parent
    found = _stat(folder, "--save-weights")
    if found is None:
        raise ConfigError(f"{path}: the folder {folder} does not exist")
    if not stat.S_ISDIR(found.st_mode):
        raise ConfigError(f"{path}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(f"{path}: the folder {folder} is not writable")
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".rtctl-", suffix=".probe")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot write in the folder {folder}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(probe)


def _stat(path, purpose: str) -> os.stat_result | None:
    """os.stat of ``path`` (following links), None if nothing is there; ConfigError if it cannot be looked at."""
    try:
        return os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:       # a parent that is a file, a loop of links, a name too long
        raise ConfigError(f"{path}: cannot be used for {purpose}: {exc.strerror or exc}") from None


def _kind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return f"is {kind}"
    return "is not a regular file"


def load_weights(path: str | os.PathLike, controller: Controller) -> None:
    """Restore a memory saved by :func:`save_weights` into ``controller`` for a warm
    start (then :meth:`Controller.start_warm`: DNBS restarts its integrators by default).

    Raises ConfigError ``PATH: problem`` (the module docstring lists what is
    refused) for any file that is not this controller's weights for this robot;
    the controller is then unchanged.  Reads at most FILE_FLOOR bytes or twice
    what the controller's state takes, whichever is more, and decompresses no
    member beyond the size its array can have.
    """
    expected = controller.state_dict()
    with _open_regular(path, _file_limit(expected)) as f:
        arrays = _read_archive(path, f, controller, expected)
    missing = sorted(set(expected) - set(arrays) - controller.optional_state())
    if missing:
        raise ConfigError(f"{path}: {missing[0]} missing from the weights of a {controller.name} controller")
    try:
        controller.load_state(arrays)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    controller.start_warm()


def _member_limit(here: np.ndarray) -> int:
    """Bytes an .npy member holding an array shaped like ``here`` can need."""
    return HEADER_MAX + here.size * ITEM_MAX


def _file_limit(expected: dict[str, np.ndarray]) -> int:
    members = sum(_member_limit(here) + ENTRY_OVERHEAD + 2 * len(key) for key, here in expected.items())
    return max(FILE_FLOOR, 2 * (members + META_MAX + ENTRY_OVERHEAD))


def _open_regular(path, limit: int):
    """``path`` opened for binary reading; ConfigError unless it is a regular file of at most ``limit`` bytes.

    Checked before opening, as a FIFO's open blocks until a writer comes; checked again
    on the open file (opened non-blocking) in case ``path`` was swapped in between.
    """
    try:
        found = os.stat(path)
        _check_regular(path, found, limit)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise ConfigError(f"{path}: weights file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the weights file: {exc.strerror or exc}") from None
    f = os.fdopen(fd, "rb")
    try:
        _check_regular(path, os.fstat(fd), limit)
    except BaseException:
        f.close()
        raise
    return f


def _check_regular(path, found: os.stat_result, limit: int) -> None:
    if not stat.S_ISREG(found.st_mode):
        raise ConfigError(f"{path}: {_kind(found.st_mode)}, not a weights file")
    if found.st_size > limit:
        raise ConfigError(f"{path}: {found.st_size} bytes, more than weights of this controller take "
                          f"(at most {limit}): not a weights file for it")


def _read_archive(path, f, controller: Controller, expected: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every array of the archive, checked against ``expected`` after its ``__meta__`` against the controller."""
    try:
        with zipfile.ZipFile(f) as archive:
            members = _members(path, archive)
            if META not in members:
                raise ConfigError(f"{path}: not a weights file (no {META} entry)")
            _check_meta(path, _read_meta(path, archive, members.pop(META)), controller)
            return {key: _read_array(path, archive, info, key, expected, controller.name)
                    for key, info in members.items()}
    except MALFORMED as exc:
        raise ConfigError(f"{path}: not a weights file: {_one_line(exc)}") from None


def _members(path, archive: zipfile.ZipFile) -> dict[str, zipfile.ZipInfo]:
    """Entry name (without .npy) -> its zip record; ConfigError for what np.savez never writes."""
    out = {}
    for info in archive.infolist():
        key = info.filename.removesuffix(".npy")
        shown = _shown(info.filename)
        if key == info.filename:
            raise ConfigError(f"{path}: entry {shown} is not an .npy array: not a weights file")
        if key in out:
            raise ConfigError(f"{path}: entry {shown} twice: not a weights file")
        if info.flag_bits & 0x1:
            raise ConfigError(f"{path}: entry {shown} is encrypted: not a weights file")
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            # bzip2 and lzma decompress whole chunks unbounded; np.savez only stores or deflates
            raise ConfigError(f"{path}: entry {shown} uses compression method {info.compress_type} "
                              f"(weights files are stored or deflated)")
        out[key] = info
    return out


def _member_bytes(path, archive: zipfile.ZipFile, info: zipfile.ZipInfo, key: str, limit: int) -> bytes:
    """The member's bytes, refused from the zip directory alone if it declares more than ``limit``.
    zipfile stops at the declared size and checks the CRC there, so no more is ever decompressed."""
    if info.file_size > limit:
        raise ConfigError(f"{path}: entry {_shown(key)} unpacks to {info.file_size} bytes, "
                          f"more than its array can take ({limit})")
    with archive.open(info) as member:
        data = member.read(info.file_size)
    if len(data) != info.file_size:
        raise ConfigError(f"{path}: entry {_shown(key)} is truncated")
    return data


def _npy(path, key: str, data: bytes) -> tuple[tuple, bool, np.dtype, bytes]:
    """(shape, fortran_order, dtype, data bytes) of one .npy member, read without numpy's pickle path."""
    stream = io.BytesIO(data)
    version = np.lib.format.read_magic(stream)
    readers = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
    if version not in readers:
        raise ConfigError(f"{path}: entry {_shown(key)}: .npy format version {version[0]}.{version[1]}, "
                          f"not one np.savez writes for numbers")
    try:
        with warnings.catch_warnings():
            # compiling forged text warns (SyntaxWarning), a Python 2 header too: the error is one line
            warnings.simplefilter("ignore")
            shape, fortran, dtype = readers[version](stream, max_header_size=HEADER_MAX)
    except Exception as exc:  # noqa: BLE001
        # numpy reads the header as a Python literal (ast, and tokenize for Python 2 files): forged
        # text raises ValueError, but also TokenError, IndentationError, TypeError, RecursionError...
        raise ConfigError(f"{path}: entry {_shown(key)} has no valid .npy header: {_one_line(exc)}") from None
    return shape, fortran, dtype, data[stream.tell():]


def _read_meta(path, archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> dict:
    """The ``__meta__`` JSON object; ConfigError unless it names controller, robot (strings) and n_joints."""
    shape, _, dtype, body = _npy(path, META, _member_bytes(path, archive, info, META, META_MAX))
    if dtype.kind != "U" or shape != () or len(body) != dtype.itemsize:
        raise ConfigError(f"{path}: {META} is not a text (a {dtype} array of shape {shape}): not a weights file")
    try:
        saved = json.loads(str(np.frombuffer(body, dtype=dtype, count=1)[0]))
    except (ValueError, RecursionError) as exc:
        raise ConfigError(f"{path}: {META} is not JSON: {_one_line(exc)}") from None
    if not isinstance(saved, dict):
        raise ConfigError(f"{path}: {META} is a JSON {type(saved).__name__}, not an object")
    for key, kind, name in (("controller", str, "a text"), ("robot", str, "a text"), ("n_joints", int, "an integer")):
        if key not in saved:
            raise ConfigError(f"{path}: {META} has no {key!r}: not a weights file")
        if not isinstance(saved[key], kind) or isinstance(saved[key], bool):
            raise ConfigError(f"{path}: {META}.{key} is {_shown(repr(saved[key]))}, not {name}")
    return saved


def _check_meta(path, saved: dict, controller: Controller) -> None:
    here = _meta(controller)
    if (saved["controller"], saved["n_joints"]) != (here["controller"], here["n_joints"]):
        raise ConfigError(f"{path}: weights of a {_shown(saved['controller'])} controller for "
                          f"{saved['n_joints']} joints ({_shown(saved['robot'])}); this run has a "
                          f"{here['controller']} controller for {here['n_joints']} joints")
    if saved["robot"] != here["robot"]:
        raise ConfigError(f"{path}: weights learned on the robot {_shown(saved['robot'])}; "
                          f"this run's robot is {_shown(here['robot'])}")


def _read_array(path, archive: zipfile.ZipFile, info: zipfile.ZipInfo, key: str,
                expected: dict[str, np.ndarray], controller: str) -> np.ndarray:
    """One state array, as the dtype of ``expected[key]``; ConfigError unless its key, dtype kind,
    shape and size are the state's and (floats) every value is finite."""
    if key not in expected:
        raise ConfigError(f"{path}: unexpected entry {_shown(key)} (not in a {controller} controller's state)")
    here = expected[key]
    shape, fortran, dtype, body = _npy(path, key, _member_bytes(path, archive, info, key, _member_limit(here)))
    if dtype.kind != here.dtype.kind or dtype.itemsize > here.dtype.itemsize:
        raise ConfigError(f"{path}: {key} holds {dtype} values, expected {here.dtype}")
    if shape != here.shape:
        raise ConfigError(f"{path}: {key} has shape {shape}, expected {here.shape}")
    if len(body) != here.size * dtype.itemsize:
        raise ConfigError(f"{path}: {key} has {len(body)} bytes of data, its shape takes "
                          f"{here.size * dtype.itemsize}")
    value = np.frombuffer(body, dtype=dtype, count=here.size).reshape(shape, order="F" if fortran else "C")
    value = value.astype(here.dtype)       # a native-order copy, writable
    if value.dtype.kind == "f" and not np.isfinite(value).all():
        raise ConfigError(f"{path}: {key} holds NaN or infinite values")
    return value


def _shown(text) -> str:
    """``text`` fit for a one-line message: as it is if short and printable, else quoted and cut."""
    text = str(text)
    if text.isprintable() and len(text) <= 80:
        return text
    return repr(text[:80]) + ("..." if len(text) > 80 else "")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200] or type(exc).__name__
