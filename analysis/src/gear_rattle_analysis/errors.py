"""The one base class of bad user input in the analysis.

Every concern keeps its own error class and message format (rig files: :class:`params.RigFileError`,
run-sets: :class:`runset.RunsetError`, measured input: :class:`inputs.InputError`, map options:
:class:`maps.MapError`, bags: :class:`bag.BagError`, ...); each is a subclass of
:class:`BadInputError`, which carries the same four facts for all of them: the source (file,
option or component), the field, the value and the reason.  The command line catches
:class:`BadInputError` once and prints its one-line message with exit status 2.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["BadInputError", "OptionError", "value_text", "read_input_text", "MAX_VALUE_CHARS"]

# longest value text a message quotes: a whole section or a 5,000-digit number stays one short line
MAX_VALUE_CHARS = 80


def value_text(value: Any, limit: int = MAX_VALUE_CHARS) -> str:
    """``repr(value)`` on one line, cut to ``limit`` characters (``...`` marks the cut).

    Never raises: a value whose ``repr`` fails (an int beyond Python's digit limit for
    ``str``) is described by its type.
    """
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 - a message must always be built
        text = f"<{type(value).__name__}>"
    text = text.replace("\n", " ").replace("\r", " ")
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text


class BadInputError(Exception):
    """Bad user input: one line naming the source, the field and the value, and why.

    Parameters
    ----------
    source : str
        The file, option or component the input came from (``rigs/x.yaml``, ``option --eps``).
    field_name : str
        The field (key path, column, option) that is wrong.
    value : object
        The offending value (quoted through :func:`value_text`).
    reason : str
        What is wrong, as one sentence.
    message : str, optional
        The concern's own one-line message; by default
        ``"<source>: field '<field>' = <value>: <reason>"``.
    """

    def __init__(self, source: object, field_name: str, value: Any, reason: str, message: str | None = None) -> None:
        self.source = str(source)
        self.field_name = field_name
        self.value = value
        self.reason = reason
        if message is None:
            message = f"{self.source}: field '{field_name}' = {value_text(value)}: {reason}"
        super().__init__(" ".join(str(message).splitlines()))

    def __reduce__(self):  # pickling (multiprocessing) rebuilds the same error
        return (_rebuild, (type(self), self.__dict__.copy(), str(self)))

    def one_line(self) -> str:
        """The message as the command line prints it (always exactly one line)."""
        return str(self) or type(self).__name__


def _rebuild(cls: type, state: dict, message: str) -> BadInputError:
    exc = cls.__new__(cls)
    Exception.__init__(exc, message)
    exc.__dict__.update(state)
    return exc


def read_input_text(path: str | os.PathLike, max_bytes: int, refuse: Callable[[str, Any, str], BadInputError]) -> str:
    """The UTF-8 text of an input file: a regular file (a FIFO would block the reader) of at most ``max_bytes``.

    ``refuse(field, value, reason)`` builds the concern's error; the field is ``"<file>"``.
    """
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise refuse("<file>", str(path), "not a regular file")
        if st.st_size > max_bytes:
            raise refuse("<file>", f"{st.st_size} bytes", f"larger than {max_bytes} bytes")
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise refuse("<file>", str(path), f"cannot read: {exc.strerror or exc}") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise refuse("<file>", f"byte 0x{raw[exc.start]:02x} at offset {exc.start}", "not UTF-8 text") from None


class OptionError(BadInputError, ValueError):
    """A command-line option out of its range: ``"option <--name> = <value>: <reason>"``."""

    def __init__(self, option: str, value: object, reason: str) -> None:
        super().__init__(f"option {option}", option, value, reason,
                         message=f"option {option} = {value_text(value)}: {reason}")
