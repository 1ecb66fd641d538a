"""Output that a reader who has gone does not turn into an error: ``rtctl run | head``, a closed terminal."""
from __future__ import annotations

import os
import sys


def emit(text: str, stream=None) -> None:
    """Print ``text`` to ``stream`` (default stderr) and flush.  A reader that has gone (EPIPE)
    does not end the run: the stream is pointed at /dev/null and its later output dropped, so
    that the interpreter's own flush at exit does not fail either."""
    stream = sys.stderr if stream is None else stream
    try:
        print(text, file=stream, flush=True)
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), stream.fileno())
