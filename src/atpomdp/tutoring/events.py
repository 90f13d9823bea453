"""The event log: one schema for everything a session does, exportable as CSV or JSON lines.

The CSV export uses the deployed tutor's columns: participant id, condition, session number,
timestamp (ms), question id, event type and the extra information (here as a JSON object).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, BinaryIO, TextIO

from atpomdp.readers import parse_json, shown

CSV_COLUMNS = (
    "participant_id",
    "condition",
    "session",
    "timestamp",
    "question_id",
    "type",
    "other_info",
)


class EventType(StrEnum):
    SESSION_START = "session_start"
    SESSION_END = "session_end"
    PROBLEM_SHOWN = "problem_shown"
    ATTEMPT_RIGHT = "attempt_right"
    ATTEMPT_WRONG = "attempt_wrong"
    INVALID_INPUT = "invalid_input"
    OBSERVATION = "observation"
    DECISION = "decision"
    HELP_STARTED = "help_started"
    HELP_FINISHED = "help_finished"
    HELP_INPUT = "help_input"
    BREAK_RESULT = "break_result"
    PRETEST = "pretest"
    POSTTEST = "posttest"
    ROBOT_ATTACHED = "robot_attached"
    ROBOT_DETACHED = "robot_detached"
    ROBOT_TIMEOUT = "robot_timeout"


@dataclass(frozen=True)
class Event:
    """One logged event.

    ``data`` holds JSON-serialisable extras; by type: attempts carry ``answer``, ``seconds``,
    ``attempt`` (1-3); observations carry ``observation`` (``R-slow``...) and ``belief``
    (list over the 32 states); decisions carry ``action``, ``action_values`` (one per action),
    ``belief`` and ``alternative_action`` (what the other condition's policy would have chosen);
    robot events carry ``robot`` (the name it attached with) and, for a timeout, ``utterance_id``
    (the first utterance not reported spoken) and ``timeout_s``.
    """

    student_id: str
    condition: str
    session_number: int
    timestamp_ms: int
    type: EventType
    problem_id: str | None = None
    data: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["type"] = str(self.type)
        return out

    @classmethod
    def from_dict(cls, row: dict[str, Any]) -> Event:
        return cls(
            student_id=str(row["student_id"]),
            condition=str(row["condition"]),
            session_number=int(row["session_number"]),
            timestamp_ms=int(row["timestamp_ms"]),
            type=EventType(row["type"]),
            problem_id=row.get("problem_id"),
            data=dict(row.get("data") or {}),
        )

    def to_csv_row(self) -> list[str]:
        return [
            self.student_id,
            self.condition,
            str(self.session_number),
            str(self.timestamp_ms),
            self.problem_id or "",
            str(self.type),
            json.dumps(self.data, separators=(",", ":"), sort_keys=True),
        ]


def write_csv(events: Iterable[Event], out: TextIO) -> None:
    """The header and one row per event."""
    csv.writer(out).writerow(CSV_COLUMNS)
    csv_rows(events, out)


def csv_rows(events: Iterable[Event], out: TextIO) -> None:
    """One CSV row per event, without the header (for a log written in pieces)."""
    writer = csv.writer(out)
    for event in events:
        writer.writerow(event.to_csv_row())


def write_jsonl(events: Iterable[Event], out: TextIO) -> None:
    out.writelines(json.dumps(event.to_dict(), separators=(",", ":")) + "\n" for event in events)


class EventLogError(ValueError):
    """A file is not an event log (the message names the file, line and field)."""


#: The longest line of a text log: an event is a few kB (a belief of 32 numbers), a log may
#: be hundreds of MB, so the log is streamed and each line (and field) is bounded instead.
MAX_LINE_CHARS = 1024 * 1024
#: The deepest nesting of ``other_info`` (the project's events nest two levels).
MAX_DATA_DEPTH = 64
#: Digits of an integer field (int64 has 19).
_MAX_INT_DIGITS = 20
_INT32 = 2**31
_INT64 = 2**63


def _lines(source: BinaryIO | TextIO, origin: str, counted: list[int]) -> Iterator[str]:
    """The lines of ``source`` as text, each checked to be UTF-8 and at most
    :data:`MAX_LINE_CHARS` long; ``counted[0]`` is the number of the last line given."""
    while True:
        data = source.readline(MAX_LINE_CHARS + 1)
        if not data:
            return
        counted[0] += 1
        where = f"{origin}, line {counted[0]}"
        if len(data) > MAX_LINE_CHARS:
            raise EventLogError(
                f"{where}: longer than {MAX_LINE_CHARS} bytes; an event is a few kB."
            )
        if isinstance(data, str):  # an already decoded source (a text export in memory)
            yield data.removeprefix("\ufeff") if counted[0] == 1 else data
            continue
        try:
            yield data.decode("utf-8-sig" if counted[0] == 1 else "utf-8")
        except UnicodeDecodeError as exc:
            raise EventLogError(
                f"{where}: not UTF-8 text (byte {data[exc.start]:#04x} at column {exc.start + 1})."
            ) from None


def _integer(value: object, where: str, bound: int) -> int:
    """``value`` (an int, or its digits as text) as an int in [-bound, bound)."""
    number = value if type(value) is int else None
    if type(value) is str:
        text = value.strip()
        digits = text[1:] if text[:1] in ("+", "-") else text
        if 0 < len(digits) <= _MAX_INT_DIGITS and digits.isascii() and digits.isdigit():
            number = int(text)
    if number is None or not -bound <= number < bound:
        raise EventLogError(
            f"{where}: must be an integer in [{-bound}, {bound}). Got {shown(value)} instead."
        )
    return number


def _text_field(value: object, where: str, optional: bool = False) -> str | None:
    if value is None and optional:
        return None
    if type(value) is not str or not (value or optional):
        raise EventLogError(
            f"{where}: must be {'text' if optional else 'non-empty text'}. Got {shown(value)} "
            "instead."
        )
    return value or None


def _data(value: object, where: str) -> dict[str, Any]:
    """``other_info``: a JSON object (or nothing) nested at most :data:`MAX_DATA_DEPTH` deep."""
    if value is None:
        return {}
    if type(value) is not dict:
        raise EventLogError(f"{where}: must be a JSON object. Got {shown(value)} instead.")
    level: list[Any] = [value]
    for _ in range(MAX_DATA_DEPTH):
        level = [
            v
            for item in level
            for v in (item.values() if type(item) is dict else item)
            if type(v) in (dict, list)
        ]
        if not level:
            return value
    raise EventLogError(f"{where}: nested more than {MAX_DATA_DEPTH} levels deep.")


def _event(record: dict[str, Any], where: str, names: tuple[str, ...]) -> Event:
    """An event from one record's fields, named ``names`` (participant, condition, session,
    timestamp, question, type, data) in the file; each is checked, the error names the field."""
    student, condition, session, timestamp, question, kind, data = (
        record.get(name) for name in names
    )

    def at(i: int) -> str:
        return f"{where}, field {names[i]!r}"

    if kind not in _EVENT_TYPES:
        raise EventLogError(f"{at(5)}: not an event type. Got {shown(kind)} instead.")
    return Event(
        student_id=_text_field(student, at(0)) or "",
        condition=_text_field(condition, at(1)) or "",
        session_number=_integer(session, at(2), _INT32),
        timestamp_ms=_integer(timestamp, at(3), _INT64),
        type=EventType(kind),
        problem_id=_text_field(question, at(4), optional=True),
        data=_data(data, at(6)),
    )


_EVENT_TYPES = frozenset(str(t) for t in EventType)
_JSONL_NAMES = (
    "student_id",
    "condition",
    "session_number",
    "timestamp_ms",
    "problem_id",
    "type",
    "data",
)


def read_csv(source: BinaryIO | TextIO, origin: str = "<csv>") -> Iterator[Event]:
    """The events of a CSV log (:data:`CSV_COLUMNS`), streamed; malformed input is an
    :class:`EventLogError` naming the line and field."""
    counted = [0]
    reader = csv.DictReader(_lines(source, origin, counted))
    try:
        header = reader.fieldnames
        missing = sorted(set(CSV_COLUMNS) - set(header or ()))
        if missing:
            raise EventLogError(
                f"{origin}, line 1: missing columns {missing} (expected {', '.join(CSV_COLUMNS)})."
            )
        for row in reader:
            where = f"{origin}, line {counted[0]}"
            if None in row or None in row.values():
                raise EventLogError(
                    f"{where}: {len(CSV_COLUMNS)} fields expected (as the header has)."
                )
            text = row["other_info"]
            data = parse_json(text, f"{where}, field 'other_info'", EventLogError) if text else None
            yield _event({**row, "other_info": data}, where, CSV_COLUMNS)
    except csv.Error as exc:
        raise EventLogError(f"{origin}, line {counted[0]}: not CSV: {exc}.") from None


def read_jsonl(source: BinaryIO | TextIO, origin: str = "<jsonl>") -> Iterator[Event]:
    """The events of a JSON-lines log (one :meth:`Event.to_dict` per line), streamed."""
    counted = [0]
    for text in _lines(source, origin, counted):
        if text.strip():
            where = f"{origin}, line {counted[0]}"
            record = parse_json(text, where, EventLogError)
            if type(record) is not dict:
                raise EventLogError(
                    f"{where}: must be a JSON object (one event). Got {shown(record)} instead."
                )
            yield _event(record, where, _JSONL_NAMES)


@contextmanager
def open_events(path: str | Path) -> Iterator[Iterator[Event]]:
    """The events of an exported text log (``.csv`` or ``.jsonl``), streamed from the open file."""
    path = Path(path)
    try:
        handle = path.open("rb")
    except OSError as exc:
        raise EventLogError(f"{path}: cannot read the event log: {exc.strerror or exc}") from None
    with handle:
        reader = read_csv if path.suffix == ".csv" else read_jsonl
        yield reader(handle, origin=str(path))


def read_events(path: str | Path) -> list[Event]:
    """Read an exported text log (``.csv`` or ``.jsonl``; Parquet: :mod:`.event_table`)."""
    with open_events(path) as events:
        return list(events)


def to_csv_text(events: Iterable[Event]) -> str:
    buf = io.StringIO()
    write_csv(events, buf)
    return buf.getvalue()
