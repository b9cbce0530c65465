"""The shared GRIO key on disk: one owner-only file, read by the PC and the controller (no ROS).

A key file holds the shared key as hexadecimal text (at least 16 bytes = 32 hex digits; the suite
makes 32-byte keys), optionally followed by a newline::

    umask 077; python -c "import secrets; print(secrets.token_hex(32))" > grio.key

It must be a regular file owned by the user reading it and neither readable nor writable by group
or others (mode 0600 or 0400): :func:`load_key_file` refuses anything else with one line naming
the file and its mode.  The key is never taken from a command line (it would show in ``ps``);
configuration names the file.
"""

from __future__ import annotations

import atexit
import os
import secrets
import shutil
import stat
import tempfile
from pathlib import Path

from ..protocol import MIN_SHARED_KEY_BYTES

__all__ = ["KEY_FILE_ENV", "KeyFileError", "create_key_file", "create_temporary_key_file", "load_key_file"]

KEY_FILE_ENV = "GRIO_KEY_FILE"
"""Environment variable naming the key file for a driver configured without ``key_file``."""

_MAX_KEY_FILE_BYTES = 4096
_NEW_KEY_BYTES = 32


class KeyFileError(ValueError):
    """A key file is missing, unsafe (group/world access, foreign owner) or malformed."""


def load_key_file(path: str | os.PathLike[str]) -> bytes:
    """Read the shared key from an owner-only key file.

    Parameters
    ----------
    path : str or path-like
        The key file.

    Returns
    -------
    bytes
        The key (at least ``MIN_SHARED_KEY_BYTES`` bytes).

    Raises
    ------
    KeyFileError
        One line naming the file: it cannot be opened, is not a regular file, is accessible to
        group or others (its mode is named), belongs to another user, or does not hold a key.
    """
    name = os.fspath(path)
    if not name:
        raise KeyFileError("no key file given (the GRIO protocol needs the shared key file)")
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise KeyFileError(f"{name}: cannot open the key file: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise KeyFileError(f"{name}: the key file is not a regular file")
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise KeyFileError(
                f"{name}: the key file has mode {mode:04o}, readable or writable by group/others; "
                f"make it owner-only (chmod 600 {name})"
            )
        if hasattr(os, "geteuid") and st.st_uid != os.geteuid():
            raise KeyFileError(f"{name}: the key file belongs to uid {st.st_uid}, not to this user ({os.geteuid()})")
        raw = os.read(fd, _MAX_KEY_FILE_BYTES + 1)
    finally:
        os.close(fd)
    if len(raw) > _MAX_KEY_FILE_BYTES:
        raise KeyFileError(f"{name}: the key file is longer than {_MAX_KEY_FILE_BYTES} bytes")
    try:
        key = bytes.fromhex(raw.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        raise KeyFileError(f"{name}: the key file does not hold a hexadecimal key") from None
    if len(key) < MIN_SHARED_KEY_BYTES:
        raise KeyFileError(
            f"{name}: the key is {len(key)} bytes, at least {MIN_SHARED_KEY_BYTES} are needed "
            f"({2 * MIN_SHARED_KEY_BYTES} hex digits)"
        )
    return key


def create_key_file(path: str | os.PathLike[str]) -> Path:
    """Write a new random 32-byte key to ``path`` (mode 0600, created exclusively).

    Parameters
    ----------
    path : str or path-like
        Where to write; the file must not exist (a key is never overwritten).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    KeyFileError
        The file exists or cannot be created.
    """
    target = Path(path)
    try:
        fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o600)
    except FileExistsError:
        raise KeyFileError(f"{target}: a key file already exists (never overwritten)") from None
    except OSError as exc:
        raise KeyFileError(f"{target}: cannot create the key file: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, 0o600)  # whatever the umask
        os.write(fd, (secrets.token_hex(_NEW_KEY_BYTES) + "\n").encode("ascii"))
    finally:
        os.close(fd)
    return target


def create_temporary_key_file() -> Path:
    """A new key file in a private (0700) temporary directory, removed when the process exits.

    The simulated rig's launch configurations use it (variable value ``auto_key_file``), so the
    simulated controller and the PC side share a fresh key with no step by the user.
    """
    directory = tempfile.mkdtemp(prefix="rattle-grio-key-")
    atexit.register(shutil.rmtree, directory, True)
    return create_key_file(Path(directory) / "grio.key")
