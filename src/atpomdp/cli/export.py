"""``atpomdp export``: the event log of a tutor's database as CSV, JSON lines or Parquet."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import typer

from atpomdp.cli.common import console, fail
from atpomdp.runtime import DEFAULT_DB, database_url
from atpomdp.storage import SqlStore, make_engine, upgrade
from atpomdp.tutoring.event_table import EventLogWriter, EventTableError, read_log


class LogFormat(StrEnum):
    csv = "csv"
    jsonl = "jsonl"
    parquet = "parquet"


def export(
    out: Path = typer.Option(..., "--out", help="File to write."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLite file or database URL."),
    log_file: Path = typer.Option(
        None,
        "--log",
        help="Convert this event log file (.parquet, .csv, .jsonl) instead of reading a database.",
    ),
    fmt: LogFormat = typer.Option(
        LogFormat.csv,
        "--format",
        help="csv (the deployed tutor's columns), jsonl, or parquet (the same columns, typed).",
    ),
    student: str = typer.Option(None, "--student", help="Only this student's events."),
) -> None:
    """Export the event log (every student, or one) as CSV, JSON lines or Parquet, from the
    tutor's database or from another log file."""
    if log_file is not None:
        try:
            table = read_log(log_file)
        except (EventTableError, ValueError, OSError) as exc:
            raise fail(f"--log: {exc}") from None
        if student is not None:
            table = table.filter(
                pc.equal(table.column("participant_id").cast(pa.string()), student)
            )
            if table.num_rows == 0:
                raise fail(f"{log_file}: no student {student!r}")
        with EventLogWriter(out, fmt.value) as log:
            log.write(table)
        console.print(f"wrote {log.rows} events to {out}")
        return
    url = database_url(db)
    if "://" not in db and not Path(db).is_file():
        raise fail(f"{db}: no such database file")
    engine = make_engine(url)
    upgrade(engine)
    store = SqlStore(engine)
    if student is not None and store.get_student(student) is None:
        raise fail(f"{db}: no student {student!r}")
    events = store.events(student)
    with EventLogWriter(out, fmt.value) as log:
        log.write(events)
    engine.dispose()
    console.print(f"wrote {len(events)} events to {out}")
