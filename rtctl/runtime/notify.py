"""The systemd notify protocol, spoken directly (no libsystemd).

Under ``Type=notify`` systemd passes ``$NOTIFY_SOCKET``: a Unix datagram
socket, either a filesystem path (``/run/systemd/notify``) or an abstract
name written with a leading ``@``.  The service tells systemd its state by
sending newline-separated ``KEY=VALUE`` assignments, one message per
datagram (sd_notify(3)):

=================  ==================================================
``READY=1``        start-up is finished (after warm-up: kernels
                   compiled, drives enabled)
``STATUS=...``     one line of free text, shown by ``systemctl status``
``WATCHDOG=1``     "still alive"; with ``WatchdogSec=`` systemd kills
                   and restarts the service when this stops arriving
``WATCHDOG=trigger``  ask systemd to act as if the watchdog expired
``STOPPING=1``     a controlled stop has begun
=================  ==================================================

With ``WatchdogSec=`` set, systemd also passes ``$WATCHDOG_USEC`` (the
timeout in microseconds) and ``$WATCHDOG_PID`` (the process expected to
ping).  sd_watchdog_enabled(3) recommends pinging at half the timeout;
:attr:`Notifier.watchdog_interval` is that half, in seconds.

Use::

    notifier = Notifier.from_environment()      # no-op when not under systemd
    notifier.ready("running arm.yaml at 400 Hz")
    # in a side thread, every 50-100 ms, only while the loop says it is healthy:
    notifier.ping()                              # sends WATCHDOG=1 at most once per interval
    notifier.stopping("SIGTERM: SS1 ramp")
    notifier.close()

Nothing here blocks or raises into the caller once the notifier exists: the
socket is non-blocking, and a failed send (socket gone, ``EAGAIN``, path
too long) is counted in :attr:`Notifier.errors` and kept in
:attr:`Notifier.last_error`; the method returns ``False``.  Each method
takes a lock for the microseconds a ``sendto`` lasts, so the notifier may be
shared between threads; still, keep the control tick itself free of it
(no I/O in the loop) and call it from a side thread.
"""
from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable, Mapping

from rtctl.model.errors import RtctlError

#: Longest STATUS text sent, in characters; systemctl shows one line anyway.
STATUS_MAX_CHARS = 200


class NotifyError(RtctlError):
    """``$NOTIFY_SOCKET`` or ``$WATCHDOG_USEC`` cannot be used (malformed value).

    Raised only by the :class:`Notifier` constructor;
    :meth:`Notifier.from_environment` never raises it but records it in
    ``last_error`` of a disabled notifier.
    """


def socket_address(notify_socket: str) -> str:
    """The ``AF_UNIX`` address for a ``$NOTIFY_SOCKET`` value.

    ``/path`` stays as it is; ``@name`` becomes the abstract name
    ``"\\0name"``.  Raises :class:`NotifyError` for anything else (systemd
    >= 254 also knows ``vsock:``, which this daemon does not need).
    """
    if notify_socket.startswith("/"):
        return notify_socket
    if notify_socket.startswith("@") and len(notify_socket) > 1:
        return "\0" + notify_socket[1:]
    raise NotifyError(f"NOTIFY_SOCKET={notify_socket!r}: expected an absolute path or an "
                      f"abstract name starting with '@'")


def watchdog_interval(watchdog_usec: str | None, watchdog_pid: str | None,
                      pid: int) -> float | None:
    """Ping interval in seconds (half of ``$WATCHDOG_USEC``), or None when not ours to ping.

    None when ``watchdog_usec`` is unset or empty, or ``watchdog_pid`` is set
    and is not ``pid`` (the watchdog belongs to another process).  Raises
    :class:`NotifyError` when ``watchdog_usec`` is not a positive integer or
    ``watchdog_pid`` is not an integer.
    """
    if not watchdog_usec:
        return None
    if watchdog_pid:
        try:
            if int(watchdog_pid) != pid:
                return None
        except ValueError:
            raise NotifyError(f"WATCHDOG_PID={watchdog_pid!r}: expected a process id") from None
    try:
        usec = int(watchdog_usec)
    except ValueError:
        usec = 0
    if usec <= 0:
        raise NotifyError(f"WATCHDOG_USEC={watchdog_usec!r}: expected a positive integer "
                          f"(microseconds)")
    return usec / 2e6


class Notifier:
    """Sends sd_notify messages to one Unix datagram socket, never blocking, never raising.

    ``notify_socket``: the ``$NOTIFY_SOCKET`` value (path or ``@abstract``);
    None gives a disabled notifier whose methods do nothing and return False.
    ``watchdog_interval``: seconds between ``WATCHDOG=1`` pings (half of
    ``$WATCHDOG_USEC``); None: no watchdog, :meth:`ping` sends nothing.
    ``clock``: monotonic time in seconds, used when a method gets no ``now``
    (tests inject a fake one).  Raises :class:`NotifyError` for a malformed
    ``notify_socket``; a socket that cannot even be created (e.g.
    ``RestrictAddressFamilies=`` without ``AF_UNIX``) is not raised but
    counted, and the notifier stays disabled.

    Every sending method returns True when the datagram went out, False when
    the notifier is disabled, nothing was due, or the send failed.
    """

    def __init__(self, notify_socket: str | None, watchdog_interval: float | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.address = None if notify_socket is None else socket_address(notify_socket)
        self.watchdog_interval = watchdog_interval if self.address is not None else None
        self.errors = 0
        self.last_error: Exception | None = None
        self.sent = 0
        self._clock = clock
        self._last_ping: float | None = None
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        if self.address is not None:
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            except OSError as e:
                self._record(e)

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] | None = None, pid: int | None = None,
                         clock: Callable[[], float] = time.monotonic) -> Notifier:
        """A notifier for ``$NOTIFY_SOCKET``, ``$WATCHDOG_USEC`` and ``$WATCHDOG_PID``.

        ``environ`` defaults to ``os.environ``, ``pid`` to ``os.getpid()``.
        Never raises: unset ``NOTIFY_SOCKET`` gives a disabled notifier; a
        malformed value gives a disabled notifier with ``errors == 1`` and the
        :class:`NotifyError` in ``last_error`` (report it at start-up).
        A bad ``WATCHDOG_USEC`` alone disables only the watchdog.
        """
        env = os.environ if environ is None else environ
        pid = os.getpid() if pid is None else pid
        try:
            notifier = cls(env.get("NOTIFY_SOCKET") or None, clock=clock)
        except NotifyError as e:
            notifier = cls(None, clock=clock)
            notifier._record(e)
            return notifier
        if notifier.enabled:
            try:
                notifier.watchdog_interval = watchdog_interval(
                    env.get("WATCHDOG_USEC"), env.get("WATCHDOG_PID"), pid)
            except NotifyError as e:
                notifier._record(e)
        return notifier

    @property
    def enabled(self) -> bool:
        """True when there is a socket to send to."""
        return self._sock is not None

    @property
    def watchdog_enabled(self) -> bool:
        """True when :meth:`ping` will ever send (a watchdog is configured and is ours)."""
        return self.enabled and self.watchdog_interval is not None

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (with ``STATUS=`` in the same datagram when given): start-up done."""
        return self._send("READY=1", status)

    def status(self, text: str) -> bool:
        """``STATUS=<text>``, made one line (runs of whitespace, newlines included, become one
        space; cut at STATUS_MAX_CHARS)."""
        return self._send(None, text)

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1`` (with ``STATUS=`` when given): a controlled stop has begun."""
        return self._send("STOPPING=1", status)

    def watchdog_due(self, now: float | None = None) -> bool:
        """True when a watchdog is ours and the last good ping is one interval old (or none yet).

        ``now``: monotonic seconds; default the notifier's clock.
        """
        if not self.watchdog_enabled:
            return False
        now = self._clock() if now is None else now
        return self._last_ping is None or now - self._last_ping >= self.watchdog_interval

    def ping(self, now: float | None = None) -> bool:
        """``WATCHDOG=1`` if :meth:`watchdog_due`, else nothing: call it as often as you like.

        Call it only while the loop reports itself healthy; a stalled or
        faulted loop stops calling it, and systemd's watchdog fires one
        ``WatchdogSec`` after the last ping.  A failed send does not count as
        a ping, so the next call tries again.
        """
        now = self._clock() if now is None else now
        if not self.watchdog_due(now):
            return False
        if not self._send("WATCHDOG=1", None):
            return False
        self._last_ping = now
        return True

    def trigger_watchdog(self) -> bool:
        """``WATCHDOG=trigger``: systemd acts as on a watchdog timeout (e.g. restarts the unit)."""
        return self._send("WATCHDOG=trigger", None)

    def close(self) -> None:
        """Close the socket; later calls do nothing.  Safe to call twice."""
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None

    def __enter__(self) -> Notifier:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _send(self, assignment: str | None, status: str | None) -> bool:
        lines = [] if assignment is None else [assignment]
        if status is not None:
            lines.append("STATUS=" + _one_line(status))
        data = "\n".join(lines).encode("utf-8", errors="replace")
        with self._lock:
            if self._sock is None:
                return False
            try:
                self._sock.sendto(data, self.address)
            except OSError as e:  # BlockingIOError (EAGAIN) included: never wait for systemd
                self._record(e)
                return False
            self.sent += 1
            return True

    def _record(self, error: Exception) -> None:
        self.errors += 1
        self.last_error = error


def _one_line(text: str) -> str:
    return " ".join(text.split())[:STATUS_MAX_CHARS]
