"""Process diagnostics shared by the suite's processes."""

from __future__ import annotations

import faulthandler
import io
import signal
import sys

__all__ = ["enable_stack_dumps"]


def enable_stack_dumps(signum: int = signal.SIGUSR1) -> bool:
    """Dump the stacks of all threads to the process's real stderr on ``signum`` (faulthandler).

    The launcher sends SIGUSR1 to a process that ignored SIGINT and SIGTERM before it kills it, so
    the log says where it hung.  Written to ``sys.__stderr__`` (the file descriptor the process
    started with), so a replaced ``sys.stderr`` (pytest's capture) does not stop it.  Returns False
    when there is no usable stderr descriptor (the process then runs without the dump).
    """
    stream = sys.__stderr__
    try:
        if stream is None:
            return False
        faulthandler.register(signum, file=stream, all_threads=True)
        return True
    except (AttributeError, ValueError, OSError, io.UnsupportedOperation):
        return False
