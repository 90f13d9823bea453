"""The event log: one schema for everything a session does, exportable as CSV or JSON lines.

The CSV export uses the deployed tutor's columns: participant id, condition, session number,
timestamp (ms), question id, event type and the extra information (here as a JSON object).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, TextIO

CSV_COLUMNS = ("participant_id", "condition", "session", "timestamp", "question_id", "type", "other_info")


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


def read_csv(source: TextIO, origin: str = "<csv>") -> Iterator[Event]:
    reader = csv.DictReader(source)
    missing = set(CSV_COLUMNS) - set(reader.fieldnames or ())
    if missing:
        raise ValueError(f"{origin}: missing columns {sorted(missing)}")
    for line, row in enumerate(reader, start=2):
        try:
            yield Event(
                student_id=row["participant_id"],
                condition=row["condition"],
                session_number=int(row["session"]),
                timestamp_ms=int(row["timestamp"]),
                type=EventType(row["type"]),
                problem_id=row["question_id"] or None,
                data=json.loads(row["other_info"]) if row["other_info"] else {},
            )
        except (ValueError, KeyError) as exc:
            raise ValueError(f"{origin}: line {line}: {exc}") from None


def read_jsonl(source: TextIO, origin: str = "<jsonl>") -> Iterator[Event]:
    for line, text in enumerate(source, start=1):
        if text.strip():
            try:
                yield Event.from_dict(json.loads(text))
            except (ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"{origin}: line {line}: {exc}") from None


def read_events(path: str | Path) -> list[Event]:
    """Read an exported text log (``.csv`` or ``.jsonl``; Parquet: :mod:`.event_table`)."""
    path = Path(path)
    with path.open(newline="") as f:
        reader = read_csv if path.suffix == ".csv" else read_jsonl
        return list(reader(f, origin=str(path)))


def to_csv_text(events: Iterable[Event]) -> str:
    buf = io.StringIO()
    write_csv(events, buf)
    return buf.getvalue()
