"""Files the user names (the flight config, track files, weights): read only when they are regular files of a
bounded size, and quoted in error messages only as a short excerpt.

`read_user_file(path, max_bytes, what)` refuses a missing file, a directory, a FIFO, a device (`/dev/zero`)
or a socket before reading a byte, and a file larger than `max_bytes`; it opens with O_NONBLOCK, so a path
swapped for a FIFO between the check and the open cannot hang the reader either. `check_user_file` is the
same check for files another library opens itself (onnxruntime, torch, numpy). Every refusal is one
`UserFileError` line naming the file. `excerpt(value)` is the at most ~60-character repr an error message
may quote of a value read from such a file.

Imports nothing from the project, so every layer may use it.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

EXCERPT_CHARS = 60
PATH_CHARS = 200  # a longer path is cut in messages (a config may name a megabyte-long one)


class UserFileError(ValueError):
    """A user-named file that cannot be read as one: one line naming the file."""


def excerpt(value: Any, limit: int = EXCERPT_CHARS) -> str:
    """`repr(value)`, cut to `limit` characters with "…"; never fails (deep nesting, huge integers)."""
    if isinstance(value, (str, bytes)) and len(value) > limit:
        value = value[: limit + 1]  # the repr of a prefix: no need to quote megabytes to cut them again
    try:
        text = repr(value)
    except (ValueError, RecursionError):  # an int past the digit limit; a structure nested too deeply
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[:limit] + "…"


def shown_path(path: str | Path) -> str:
    """A path as a message names it: whole up to PATH_CHARS characters, else cut with "…"; quoted (repr) when
    it holds a newline or another unprintable character, so the message stays one line."""
    text = str(path)
    text = text if len(text) <= PATH_CHARS else text[:PATH_CHARS] + "…"
    return text if text.isprintable() else repr(text)


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _refuse_mode(path: Path, st: os.stat_result, max_bytes: int, what: str) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise UserFileError(f"{shown_path(path)}: not a file ({_kind(st.st_mode)}); expected a {what}")
    if st.st_size > max_bytes:
        raise UserFileError(f"{shown_path(path)}: larger than {max_bytes} bytes; not a {what}")


def check_user_file(path: str | Path, max_bytes: int, what: str) -> int:
    """The size of a regular file of at most `max_bytes` (symbolic links followed); UserFileError otherwise."""
    p = Path(path)
    try:
        st = os.stat(p)
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the name
        reason = getattr(exc, "strerror", None) or type(exc).__name__
        raise UserFileError(f"{shown_path(p)}: cannot read: {reason}") from None
    _refuse_mode(p, st, max_bytes, what)
    return st.st_size


def read_user_file(path: str | Path, max_bytes: int, what: str) -> bytes:
    """The bytes of a regular file of at most `max_bytes`; UserFileError (one line naming it) otherwise."""
    p = Path(path)
    check_user_file(p, max_bytes, what)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(p, flags)
    except OSError as exc:
        raise UserFileError(f"{shown_path(p)}: cannot read: {exc.strerror or type(exc).__name__}") from None
    try:
        _refuse_mode(p, os.fstat(fd), max_bytes, what)  # the file opened, not the one checked
        chunks: list[bytes] = []
        size = 0
        while size <= max_bytes:
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise UserFileError(f"{shown_path(p)}: cannot read: {exc.strerror or type(exc).__name__}") from None
    finally:
        os.close(fd)
    if size > max_bytes:  # it grew after the check
        raise UserFileError(f"{shown_path(p)}: larger than {max_bytes} bytes; not a {what}")
    return b"".join(chunks)
