"""The daemon's Unix stream sockets (status, commands): made safely, and reached with one deadline.

Both the status socket (rtctl.runtime.status) and the command socket
(rtctl.runtime.commands) are made here, by the same rules, so that neither can
be turned against the daemon's user or take another daemon's place.

Who may connect.  The socket is mode 0660: the daemon's user and group (the
process's group, or the folder's if the folder is set-group-ID) may connect,
nobody else.  Under the unit (``User=rtctl``, ``Group=rtctl``,
``RuntimeDirectoryMode=0750``) that is the rtctl user and the operators in
the rtctl group (docs/install.md); others cannot even enter the folder.

Creating it (:class:`ListeningSocket`).  The path (``status.socket``,
``commands.socket``) must be a path: an abstract name (a leading NUL or
``@``) is refused, since every local user may connect to one.  What the path
holds already decides:

- nothing: the socket is made;
- a stale socket (connecting to it is refused, ECONNREFUSED: its daemon is
  gone): replaced;
- anything else is refused with a :class:`ConfigError` naming the key, the
  path and what is there: a live socket (another daemon, which would become
  unreachable), a socket this user may not connect to, a regular file, a
  directory, a symbolic link, a FIFO or device.  The supervisor makes the
  sockets before any drive is enabled.

The socket is bound under a temporary name in the same folder, set to 0660,
set listening, and only then hard-linked to the path (``link(2)`` never
replaces what is there: a file that appears meanwhile is refused, not
overwritten) and the temporary name removed; so it is answering the moment
it appears, and two daemons starting together on one path cannot both win.
Daemons take turns at this (an exclusive ``flock`` on the folder).  A stale
socket is first renamed aside and checked to be the very socket that refused
the connection (device, inode, mtime); anything else found there is put back
and the path looked at again.  What remains is a window of microseconds in
which something another program puts at the path is moved aside and back:
only someone allowed to write the folder can do that, who could as well
remove it.

Reaching it (:func:`connect`, :func:`read_line`).  One deadline covers the
whole exchange; every way it can fail is an :class:`RtctlError` of one line
naming the path (exit 2).
"""
from __future__ import annotations

import errno
import fcntl
import os
import secrets
import socket
import stat
import time
from contextlib import contextmanager
from typing import Self

from rtctl.model.errors import ConfigError, RtctlError

MODE = 0o660              # the daemon's user and group
BACKLOG = 16              # connections the kernel queues meanwhile
SUN_PATH_MAX = 108        # bytes in sockaddr_un.sun_path (Linux)
_TMP_PREFIX = ".rtctl-"   # temporary names: .rtctl-<8 hex digits> in the socket's folder
_TMP_LEN = len(_TMP_PREFIX) + 8


# ====================================================================== the daemon's side
def _identity(st: os.stat_result) -> tuple:
    """What tells one file from another that took its place (an inode number may be reused)."""
    return st.st_dev, st.st_ino, st.st_mtime_ns


def _describe(path: str, st: os.stat_result) -> str:
    """What a file that is not a socket is, for the refusal."""
    if stat.S_ISLNK(st.st_mode):
        try:
            return f"a symbolic link (to {os.readlink(path)}) is there"
        except OSError:
            return "a symbolic link is there"
    if stat.S_ISDIR(st.st_mode):
        return "a directory is there"
    if stat.S_ISREG(st.st_mode):
        return "a regular file is there"
    return "a FIFO or device file is there"


def check_path(path: str, key: str) -> None:
    """Refuse what cannot be a listening socket's path (``key`` names the config key in messages).

    Raises ConfigError for an abstract name (a leading NUL or ``@``: any local
    user could connect) and for a path too long for ``sockaddr_un`` with room
    for the temporary name made beside it.
    """
    if path.startswith(("\0", "@")):
        raise ConfigError(f"{key} {path!r}: an abstract socket name (leading NUL or @), which any local user "
                          "may connect to; give a file-system path")
    if "\0" in path:
        raise ConfigError(f"{key} {path!r}: a NUL byte in the path")
    size, folder = len(os.fsencode(path)), os.fsencode(os.path.dirname(path) or ".")
    if size > SUN_PATH_MAX:
        raise ConfigError(f"{key} {path}: too long for a Unix socket ({size} bytes, at most {SUN_PATH_MAX})")
    if len(folder) + 1 + _TMP_LEN > SUN_PATH_MAX:
        raise ConfigError(f"{key} {path}: its folder's path is too long ({len(folder)} bytes, at most "
                          f"{SUN_PATH_MAX - 1 - _TMP_LEN}) for the temporary socket made beside it")


def _probe(path: str) -> OSError | None:
    """Connect to the socket at ``path``; None if something answers, else why not."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        probe.settimeout(1.0)
        try:
            probe.connect(path)
        except (BlockingIOError, TimeoutError):
            return None                  # listening, its backlog full: live and busy
        except OSError as exc:
            return exc
    return None


def _temporary_name(path: str) -> str:
    return os.path.join(os.path.dirname(path) or ".", _TMP_PREFIX + secrets.token_hex(4))


def _bind_temporary(sock: socket.socket, path: str) -> str:
    """Bind ``sock`` under a fresh temporary name beside ``path``; return the name."""
    for _ in range(8):
        tmp = _temporary_name(path)
        try:
            sock.bind(tmp)
            return tmp
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE:
                raise
    raise OSError(errno.EADDRINUSE, os.strerror(errno.EADDRINUSE))


class ListeningSocket:
    """A non-blocking listening socket published at ``path`` (see the module docstring for what
    is refused and why).  ``key`` (``status.socket``) and ``noun`` (``status socket``) name it in
    messages.

    Raises ConfigError if ``path`` is an abstract name, too long, or holds
    anything but a stale socket, or if the socket cannot be made there.
    """

    def __init__(self, path: str, key: str, noun: str):
        check_path(path, key)
        self.path, self.key = path, key
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        tmp = None
        try:
            tmp = _bind_temporary(self.sock, path)
            os.chmod(tmp, MODE)                    # before listen(): nobody could connect until now
            self.sock.listen(BACKLOG)
            self.sock.setblocking(False)
            self._identity = _identity(os.lstat(tmp))
            self._publish(tmp)
        except OSError as exc:
            self._abandon(tmp)
            hint = f" (an unset $VARIABLE in {key}?)" if "$" in path and exc.errno == errno.ENOENT else ""
            raise self._refuse(f"cannot create the {noun}: {exc.strerror}{hint}") from None
        except BaseException:
            self._abandon(tmp)
            raise
        os.unlink(tmp)

    def _refuse(self, what: str) -> ConfigError:
        return ConfigError(f"{self.key} {self.path}: {what}")

    def _publish(self, tmp: str) -> None:
        """Link the listening socket to the path, clearing a stale one first; refuse anything else."""
        with self._folder_lock():
            for _ in range(3):
                if self._clear():
                    try:
                        os.link(tmp, self.path, follow_symlinks=False)
                        return
                    except FileExistsError:
                        pass                       # something came meanwhile: look at it
        raise self._refuse("what is at this path keeps changing; refusing to replace it")

    def _clear(self) -> bool:
        """Make the path free for a new socket: True if it is (nothing there, or a stale socket
        removed), False if what was there changed meanwhile (look again).  Raises ConfigError
        for anything that must not be replaced."""
        path = self.path
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return True
        if not stat.S_ISSOCK(st.st_mode):
            raise self._refuse(f"{_describe(path, st)}, not a stale socket; refusing to replace it "
                               f"(remove it, or set another {self.key})")
        why = _probe(path)
        if why is None:
            raise self._refuse("another program (a running rtctl?) answers on this socket; refusing to take it "
                               f"over (stop it, or set another {self.key})")
        if isinstance(why, FileNotFoundError):
            return False
        if not isinstance(why, ConnectionRefusedError):
            raise self._refuse(f"a socket that cannot be probed is there ({why.strerror}); refusing to replace it")
        return self._remove_stale(st)

    def _remove_stale(self, st: os.stat_result) -> bool:
        """Rename the stale socket aside, remove it if it is still the one probed, else put back what came."""
        path = self.path
        aside = _temporary_name(path)
        try:
            os.rename(path, aside)
        except FileNotFoundError:
            return False
        except OSError as exc:
            raise self._refuse(f"cannot replace the stale socket there: {exc.strerror}") from None
        if _identity(os.lstat(aside)) == _identity(st):
            os.unlink(aside)
            return True
        try:                                 # not ours to remove: back where it was
            os.link(aside, path, follow_symlinks=False)
        except OSError:
            os.rename(aside, path)           # a directory cannot be hard-linked
        else:
            os.unlink(aside)
        return False

    @contextmanager
    def _folder_lock(self, wait: float = 5.0):
        """An exclusive flock on the socket's folder while a daemon clears and links the path: two
        daemons starting together take turns, so neither moves the other's new socket aside.
        Raises ConfigError if another process holds it for ``wait`` seconds."""
        try:
            fd = os.open(os.path.dirname(self.path) or ".", os.O_RDONLY | os.O_DIRECTORY)
        except OSError:                      # a folder this user may write but not read: no turns taken
            yield
            return
        try:
            deadline = time.monotonic() + wait
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        raise self._refuse(f"another process has held a lock on its folder for {wait:g} s") from None
                    time.sleep(0.01)
                except OSError:
                    break                    # a file system without flock: no turns taken, the checks still hold
            yield
        finally:
            os.close(fd)                     # releases the lock

    def _abandon(self, tmp: str | None) -> None:
        self.sock.close()
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass

    def accept(self) -> socket.socket | None:
        """A waiting connection, non-blocking; None if there is none (or no descriptor is left)."""
        try:
            conn, _ = self.sock.accept()
        except OSError:                            # EAGAIN, EMFILE: the next poll
            return None
        conn.setblocking(False)
        return conn

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        """Stop listening and remove the path, if it is still this socket."""
        self.sock.close()
        try:
            if _identity(os.lstat(self.path)) == self._identity:
                os.unlink(self.path)
        except OSError:
            pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def send_now(conn: socket.socket, reply: bytes) -> bool:
    """One non-blocking send of the whole reply; False if the client cannot take it at once
    (gone, or its buffer full), and it is dropped."""
    conn.setblocking(False)
    try:
        return conn.send(reply, socket.MSG_NOSIGNAL) == len(reply)
    except OSError:
        return False


# ====================================================================== the client's side
def check_timeout(timeout, kind: str) -> None:
    """Refuse a ``timeout`` that is not a positive number of seconds (``kind``: "status", "command")."""
    if isinstance(timeout, bool) or not (isinstance(timeout, (int, float)) and 0 < timeout < float("inf")):
        raise RtctlError(f"the {kind} timeout must be a positive number of seconds, got {timeout!r}")


def connect(sock: socket.socket, path: str, deadline: float, timeout: float, key: str, noun: str) -> None:
    """Connect ``sock`` to ``path`` by ``deadline`` (monotonic); ``timeout`` (s), ``key`` and ``noun``
    (``status.socket``, ``status socket``) are for the messages.  Raises RtctlError, one line."""
    while True:
        sock.settimeout(max(deadline - time.monotonic(), 1e-3))
        try:
            sock.connect(path)
            return
        except BlockingIOError:            # the daemon's listen backlog is full: it is busy
            if time.monotonic() >= deadline:
                raise RtctlError(f"{path}: the daemon did not take the connection within {timeout:g} s "
                                 "(busy)") from None
            time.sleep(0.02)
        except FileNotFoundError:
            raise RtctlError(f"{path}: no {noun} (is the daemon running with {key} set?)") from None
        except ConnectionRefusedError:
            raise RtctlError(f"{path}: nothing answers on this socket (the daemon has stopped, or it is not "
                             "a socket)") from None
        except PermissionError:
            raise RtctlError(f"{path}: permission denied (operators join the daemon's group: "
                             "docs/install.md)") from None
        except TimeoutError:
            raise RtctlError(f"{path}: the daemon did not take the connection within {timeout:g} s") from None
        except OSError as exc:
            raise RtctlError(f"{path}: cannot connect to the {noun}: {exc.strerror or exc}") from None


def read_line(sock: socket.socket, path: str, deadline: float, timeout: float, max_bytes: int, kind: str) -> bytes:
    """Read up to the reply's newline or the end, all by ``deadline``; at most ``max_bytes``.
    ``kind`` ("status", "command") names the reply in messages.  Raises RtctlError, one line."""
    chunks, size = [], 0
    while True:
        left = deadline - time.monotonic()
        try:
            if left <= 0:
                raise TimeoutError
            sock.settimeout(left)
            chunk = sock.recv(65536)
        except TimeoutError:
            raise RtctlError(f"{path}: no complete {kind} reply within {timeout:g} s "
                             f"({size} bytes received)") from None
        except ConnectionResetError:       # the daemon closed without reading all we sent: what came counts
            break
        except OSError as exc:
            raise RtctlError(f"{path}: the {kind} connection failed: {exc.strerror or exc}") from None
        if not chunk:
            break
        size += len(chunk)
        if size > max_bytes:
            raise RtctlError(f"{path}: the reply is over {max_bytes} bytes: not a {kind} reply")
        chunks.append(chunk)
        if b"\n" in chunk:
            break
    if not size:
        raise RtctlError(f"{path}: the daemon closed the connection without a reply")
    return b"".join(chunks)
