"""One checker for every path a user gives the launcher: input files and the output directory.

Each failure is a :class:`gpc_bringup.errors.UserPathError` whose message is one line naming the
option, the path and the reason ("config file cfg is a directory, not a file"), never an
``OSError`` or ``UnicodeDecodeError`` traceback.
"""
from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path
from typing import Final

from gpc_bringup.errors import UserPathError

MAX_INPUT_BYTES: Final = 16 << 20
"""Largest parameter or sweep file read (a parameter file is a few kB)."""


def _strerror(exc: OSError) -> str:
    return (exc.strerror or type(exc).__name__).lower()


def read_input_file(path: str | Path, what: str) -> str:
    """Return the text of the user's input file ``path``.

    Parameters
    ----------
    path : str or pathlib.Path
        The file named on the command line.
    what : str
        How messages name it, e.g. ``"config file"``.

    Raises
    ------
    UserPathError
        The path does not exist, is a directory or not a regular file, cannot be read, is larger
        than :data:`MAX_INPUT_BYTES`, or is not UTF-8 text (a NUL byte, or an invalid sequence).
    """
    p = Path(path)
    try:
        st = p.stat()
    except (FileNotFoundError, NotADirectoryError):
        raise UserPathError(f"{what} {p} does not exist") from None
    except OSError as exc:
        raise UserPathError(f"{what} {p} cannot be read: {_strerror(exc)}") from None
    if stat.S_ISDIR(st.st_mode):
        raise UserPathError(f"{what} {p} is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise UserPathError(f"{what} {p} is not a regular file")
    if st.st_size > MAX_INPUT_BYTES:
        raise UserPathError(f"{what} {p} is {st.st_size} bytes, more than the {MAX_INPUT_BYTES} a text file may have here")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise UserPathError(f"{what} {p} cannot be read: {_strerror(exc)}") from None
    nul = data.find(b"\x00")
    if nul >= 0:
        raise UserPathError(f"{what} {p} is not a text file (NUL byte at offset {nul})")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserPathError(
            f"{what} {p} is not a UTF-8 text file (byte 0x{data[exc.start]:02x} at offset {exc.start})") from None


def _probe_writable(directory: Path, what: str, shown: Path) -> None:
    try:
        fd, name = tempfile.mkstemp(prefix=".gpc_write_probe_", dir=directory)
    except OSError as exc:
        raise UserPathError(f"{what} {shown} is not writable: {_strerror(exc)}") from None
    os.close(fd)
    os.unlink(name)


def check_output_dir(path: str | Path, what: str = "--out") -> Path:
    """Create the output directory ``path`` if needed and check that files can be written in it.

    Raises
    ------
    UserPathError
        ``path`` (or one of its parents) is an existing file, or the directory cannot be created
        or written (permissions, a read-only file system, no space left).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserPathError(f"{what} {p} is a file, not a directory")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise UserPathError(f"{what} {p}: {parent} is a file, not a directory")
            break
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserPathError(f"{what} {p} cannot be created: {_strerror(exc)}") from None
    _probe_writable(p, what, p)
    return p
