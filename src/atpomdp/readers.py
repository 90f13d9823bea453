"""Reading users' text and JSON files within bounds, with errors that name the file and line.

Every file a user hands the system (parameter files, problem banks) is read through here, so the
same limits hold everywhere: at most :data:`MAX_FILE_BYTES` bytes, UTF-8 (a byte-order mark is
allowed), JSON nested less deep than the interpreter's recursion limit and integers of at most
:data:`MAX_JSON_INT_DIGITS` digits. Each limit is checked before the work it protects, and a
violation raises the caller's own error class (a :class:`ValueError` subclass), never a bare
``RecursionError``, ``UnicodeDecodeError`` or Python's 4,300-digit ``ValueError``.
Event logs, which may be hundreds of MB, are streamed instead (:mod:`atpomdp.tutoring.events`
bounds each line and parses each field's JSON here).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

#: The largest file read (parameter files are a few kB, problem banks well under a MB).
MAX_FILE_BYTES = 16 * 1024 * 1024
#: The most digits a JSON integer may have.
MAX_JSON_INT_DIGITS = 100


def shown(value: object, limit: int = 60) -> str:
    """``repr(value)`` cut to about ``limit`` characters, for quoting a user's input in an error."""
    try:
        text = repr(value)
    except RecursionError:  # JSON nested nearly as deep as json itself allows
        return f"a {type(value).__name__} nested too deeply to show"
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _line_of(data: bytes | str, offset: int) -> int:
    newline = b"\n" if isinstance(data, bytes) else "\n"
    return data.count(newline, 0, offset) + 1  # type: ignore[arg-type]


def read_text(path: Path, error: type[ValueError], what: str = "file") -> str:
    """The text of ``path``, or ``error`` naming the file (and line, for bad UTF-8)."""
    try:
        with path.open("rb") as handle:
            # The size first: read(MAX_FILE_BYTES + 1) would allocate that much for any file.
            size = os.fstat(handle.fileno()).st_size
            data = handle.read(size + 1 if 0 < size <= MAX_FILE_BYTES else MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise error(f"{path}: the {what} is larger than {MAX_FILE_BYTES // (1024 * 1024)} MB.")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(
            f"{path}, line {_line_of(data, exc.start)}: the {what} is not UTF-8 text "
            f"(byte {data[exc.start]:#04x} at offset {exc.start})."
        ) from None


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_JSON_INT_DIGITS:
        raise _TooManyDigits(text)
    return int(text)


class _TooManyDigits(Exception):
    def __init__(self, text: str) -> None:
        super().__init__(text)
        self.text = text


def parse_json(text: str, origin: str, error: type[ValueError]) -> Any:
    """``text`` as JSON, or ``error`` saying where (``origin``, line, column) and what is wrong."""
    try:
        return json.loads(text, parse_int=_bounded_int)
    except json.JSONDecodeError as exc:
        raise error(
            f"{origin}, line {exc.lineno}, column {exc.colno}: not valid JSON: {exc.msg}."
        ) from None
    except RecursionError:  # json's C scanner guards its own depth: about 1,000 levels
        raise error(
            f"{origin}: JSON nested too deeply (arrays and objects inside each other)."
        ) from None
    except _TooManyDigits as exc:
        where = text.find(exc.text)
        raise error(
            f"{origin}, line {_line_of(text, where)}: a number with {len(exc.text)} digits; "
            f"at most {MAX_JSON_INT_DIGITS} are allowed."
        ) from None
