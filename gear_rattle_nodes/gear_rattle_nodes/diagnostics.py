"""Process diagnostics and supervision shared by the launcher and the suite's processes.

* :func:`enable_stack_dumps`: the stacks of all threads on SIGUSR1 (the launcher sends it to a
  process that ignored SIGINT and SIGTERM, before it kills it);
* :class:`DieWithParent`: the launcher's ``preexec_fn``: a child gets SIGTERM when the launcher
  dies, even by SIGKILL (``PR_SET_PDEATHSIG``);
* :data:`SUPERVISOR_FD_ENV`: names the inherited read end of the launcher's liveness pipe in a
  motor process's environment; EOF on it means the launcher is gone.
"""

from __future__ import annotations

import faulthandler
import io
import os
import signal
import sys

__all__ = ["DieWithParent", "SUPERVISOR_FD_ENV", "enable_stack_dumps"]

SUPERVISOR_FD_ENV = "RATTLE_SUPERVISOR_FD"
"""Environment variable: file descriptor of the liveness pipe's read end (motor processes only)."""

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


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


class DieWithParent:
    """``preexec_fn`` of the launcher's children: SIGTERM when the launcher's starting thread ends.

    Runs in the child between fork and exec: ``prctl(PR_SET_PDEATHSIG, signum)``, then, to close
    the race with a launcher that died before the call, exits (status 1) when the parent is no
    longer ``parent_pid``.  ``prctl`` is looked up here, in the parent: the child only calls it.

    Parameters
    ----------
    parent_pid : int
        PID of the launcher (``os.getpid()`` of the process that starts the children).
    signum : int
        Signal the child gets when its parent dies.
    """

    def __init__(self, parent_pid: int, signum: int = signal.SIGTERM) -> None:
        import ctypes

        self.parent_pid = int(parent_pid)
        self.signum = int(signum)
        self._prctl = ctypes.CDLL(None, use_errno=True).prctl

    def __call__(self) -> None:
        self._prctl(_PR_SET_PDEATHSIG, self.signum, 0, 0, 0)
        if os.getppid() != self.parent_pid:
            os._exit(1)
