"""Third-party chatter off by default: native libraries (projectaria-tools' C++ readers print "Loaded #...
records" on stdout) and the logs of Dask's scheduler and workers. ``egozero -v`` (or EGOZERO_VERBOSE=1, which
the workers inherit) lets it through."""
from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
from typing import Iterator

VERBOSE_ENV = "EGOZERO_VERBOSE"


def verbose() -> bool:
    return os.environ.get(VERBOSE_ENV, "") not in ("", "0")


def set_verbose(on: bool) -> None:
    """Set for this process and for every worker process started after it."""
    os.environ[VERBOSE_ENV] = "1" if on else "0"
    quiet_logs()


def quiet_logs() -> None:
    """Dask's and friends' INFO logs to WARNING unless verbose."""
    level = logging.INFO if verbose() else logging.WARNING
    for name in ("distributed", "dask", "bokeh", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(level)


@contextlib.contextmanager
def native_output_silenced() -> Iterator[None]:
    """Within the block, whatever is written to file descriptors 1 and 2 (native code's output, and
    Python's own prints, flushed first) goes to a temporary file that is then dropped; verbose, nothing is
    redirected. The executors run every task in such a block (``executors.Quietly``): a task reports by
    its result, never by printing."""
    if verbose():
        yield
        return
    for s in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            s.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no such descriptors (embedded interpreters): nothing to silence
        yield
        return
    with tempfile.TemporaryFile() as sink:
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            yield
        finally:
            for s in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    s.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
