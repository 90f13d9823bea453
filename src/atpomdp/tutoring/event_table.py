"""The event log as columns: one Arrow schema for the log in memory and in Parquet files.

The columns are the CSV export's (the deployed tutor's): ``participant_id``, ``condition``,
``session``, ``timestamp`` (ms), ``question_id``, ``type`` and ``other_info``. In the CSV
``other_info`` is a JSON object; here it is the same object as a struct column, with one typed
field per documented key (:data:`DATA_FIELDS`) and ``extra``: the JSON text of every other key
(a help activity's view, a feedback's details; null when there is none). A key whose value
does not fit its field's type (or is null) goes to ``extra`` too, so converting events to a
table and back gives the same events.

So a Parquet log opens directly in pandas, polars or DuckDB (``other_info.seconds``), and a
study's analysis reads columns instead of building one Python object per event. The string
columns are dictionary-encoded (a study has few distinct ids, conditions and types).
"""

from __future__ import annotations

import itertools
import json
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from atpomdp.readers import parse_json
from atpomdp.tutoring.events import (
    CSV_COLUMNS,
    Event,
    EventLogError,
    EventType,
    csv_rows,
    open_events,
    write_csv,
    write_jsonl,
)

#: The typed fields of ``other_info``, by the key of :attr:`Event.data` they hold.
DATA_FIELDS: dict[str, pa.DataType] = {
    "accuracy": pa.list_(pa.int64()),
    "strategy": pa.list_(pa.int64()),
    "score": pa.float64(),
    "pretest_level": pa.int64(),
    "index": pa.int64(),
    "dividend": pa.int64(),
    "divisor": pa.int64(),
    "level": pa.int64(),
    "attempt": pa.int64(),
    "seconds": pa.float64(),
    "speed": pa.string(),
    "answer": pa.string(),
    "observation": pa.string(),
    "action": pa.string(),
    "alternative_action": pa.string(),
    "action_values": pa.list_(pa.float64()),
    "belief": pa.list_(pa.float64()),
    "reason": pa.string(),
    "mid_problem": pa.bool_(),
}
#: The field of ``other_info`` holding the JSON text of the keys without a typed field.
EXTRA = "extra"
OTHER_INFO = pa.struct(
    [pa.field(k, t) for k, t in DATA_FIELDS.items()] + [pa.field(EXTRA, pa.string())]
)
_LABEL = pa.dictionary(pa.int32(), pa.string())
#: The Arrow schema of an event table (the CSV's columns, in its order).
SCHEMA = pa.schema(
    [
        pa.field("participant_id", _LABEL, nullable=False),
        pa.field("condition", _LABEL, nullable=False),
        pa.field("session", pa.int32(), nullable=False),
        pa.field("timestamp", pa.int64(), nullable=False),
        pa.field("question_id", _LABEL),
        pa.field("type", _LABEL, nullable=False),
        pa.field("other_info", OTHER_INFO),
    ]
)
assert tuple(SCHEMA.names) == CSV_COLUMNS  # the same columns as the CSV export, in its order


#: Events converted at a time (between rows and columns).
_BATCH_ROWS = 65_536


class EventTableError(EventLogError):
    """A file or table is not an event log in this schema (the message names the file and
    column)."""


# --------------------------------------------------------------------------- events <-> table
def _fits(value: Any, kind: pa.DataType) -> bool:
    """Whether ``value`` (from JSON-like data) is held exactly by a field of type ``kind``."""
    if pa.types.is_string(kind):
        return type(value) is str
    if pa.types.is_boolean(kind):
        return type(value) is bool
    if pa.types.is_int64(kind):
        return type(value) is int and -(2**63) <= value < 2**63
    if pa.types.is_float64(kind):
        return type(value) is float or (type(value) is int and abs(value) < 2**53)
    if pa.types.is_list(kind):
        return type(value) is list and all(_fits(v, kind.value_type) for v in value)
    return False


def _split(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` as the fields of ``other_info``: typed where a key fits, the rest in ``extra``."""
    row: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    for key, value in data.items():
        kind = DATA_FIELDS.get(key)
        if kind is not None and value is not None and _fits(value, kind):
            row[key] = value
        else:
            extra[key] = value
    row[EXTRA] = json.dumps(extra, separators=(",", ":"), sort_keys=True) if extra else None
    return row


def events_to_table(events: Iterable[Event]) -> pa.Table:
    """The events as a table in :data:`SCHEMA` (in the order given)."""
    events = list(events)
    columns = {
        "participant_id": pa.array([e.student_id for e in events], pa.string()).dictionary_encode(),
        "condition": pa.array([e.condition for e in events], pa.string()).dictionary_encode(),
        "session": pa.array([e.session_number for e in events], pa.int32()),
        "timestamp": pa.array([e.timestamp_ms for e in events], pa.int64()),
        "question_id": pa.array([e.problem_id for e in events], pa.string()).dictionary_encode(),
        "type": pa.array([str(e.type) for e in events], pa.string()).dictionary_encode(),
        "other_info": pa.array([_split(e.data) for e in events], OTHER_INFO),
    }
    return pa.Table.from_pydict(columns, schema=SCHEMA)


def table_to_events(table: pa.Table, origin: str = "<table>") -> Iterator[Event]:
    """The events of a table in :data:`SCHEMA`, in its row order (one batch in memory at a time)."""
    table = conform(table, origin)
    names = list(DATA_FIELDS)
    first_row = 0
    for batch in table.to_batches(max_chunksize=_BATCH_ROWS):
        ids = batch.column("participant_id").to_pylist()
        conditions = batch.column("condition").to_pylist()
        sessions = batch.column("session").to_pylist()
        times = batch.column("timestamp").to_pylist()
        questions = batch.column("question_id").to_pylist()
        types = batch.column("type").to_pylist()
        info = batch.column("other_info")
        fields = {name: info.field(name).to_pylist() for name in names}
        extras = info.field(EXTRA).to_pylist()
        for i in range(batch.num_rows):
            data = {name: fields[name][i] for name in names if fields[name][i] is not None}
            if extras[i]:
                data.update(
                    parse_json(
                        extras[i],
                        f"{origin}, row {first_row + i}, field 'other_info.extra'",
                        EventTableError,
                    )
                )
            yield Event(
                ids[i],
                conditions[i],
                sessions[i],
                times[i],
                EventType(types[i]),
                questions[i],
                {key: data[key] for key in sorted(data)},
            )
        first_row += batch.num_rows


def conform(table: pa.Table, origin: str) -> pa.Table:
    """``table`` in :data:`SCHEMA` exactly: a table another tool wrote (plain strings, other
    integer widths, ``other_info`` with only some of the fields) is cast; a missing column or
    an unknown event type is an error naming ``origin``."""
    if table.schema.equals(SCHEMA):
        return table
    missing = [name for name in SCHEMA.names if name not in table.column_names]
    if missing:
        raise EventTableError(
            f"{origin}: the event log has no column {', '.join(map(repr, missing))}."
        )
    columns = []
    for field in SCHEMA:
        column = table.column(field.name)
        if field.name == "other_info":
            column = _conform_other_info(column, origin)
        try:
            column = column.cast(field.type)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
            raise EventTableError(f"{origin}: column {field.name!r}: {exc}") from None
        if not field.nullable and column.null_count:
            raise EventTableError(f"{origin}: column {field.name!r} has empty values.")
        columns.append(column)
    out = pa.Table.from_arrays(columns, schema=SCHEMA)
    known = {str(t) for t in EventType}
    found = (
        set(out.column("type").unique().dictionary_decode().to_pylist()) if out.num_rows else set()
    )
    if found - known:
        raise EventTableError(
            f"{origin}: column 'type' has unknown event types {sorted(found - known)}."
        )
    return out


def _conform_other_info(column: pa.ChunkedArray, origin: str) -> pa.ChunkedArray:
    if not pa.types.is_struct(column.type):
        raise EventTableError(
            f"{origin}: column 'other_info' must be a struct. Got {column.type} instead."
        )
    chunks = []
    for chunk in column.chunks:
        present = {chunk.type.field(i).name for i in range(chunk.type.num_fields)}
        children = [
            chunk.field(field.name) if field.name in present else pa.nulls(len(chunk), field.type)
            for field in OTHER_INFO
        ]
        chunks.append(
            pa.StructArray.from_arrays(children, fields=list(OTHER_INFO), mask=chunk.is_null())
        )
    return pa.chunked_array(chunks, type=OTHER_INFO)


# --------------------------------------------------------------------------- Parquet files
#: The Parquet columns written dictionary-encoded: the labels and the text fields (a few
#: distinct values each) and the session number; the other numbers are left plain (their
#: dictionary would be as large as the column: a seventh less time to write a block, and a
#: smaller file).
_DICTIONARY_COLUMNS = (
    "participant_id",
    "condition",
    "session",
    "question_id",
    "type",
    *(f"other_info.{f.name}" for f in OTHER_INFO if pa.types.is_string(f.type)),
)


class ParquetEventWriter:
    """Writes event tables to one Parquet file, one row group per :meth:`write` (a block of a
    large study at a time, so the whole log is never in memory)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.rows = 0
        self._writer = pq.ParquetWriter(
            self.path, SCHEMA, compression="zstd", use_dictionary=list(_DICTIONARY_COLUMNS)
        )

    def write(self, table: pa.Table) -> None:
        self._writer.write_table(conform(table, "<table>"), row_group_size=max(1, table.num_rows))
        self.rows += table.num_rows

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def write_parquet(events: Iterable[Event] | pa.Table, path: str | Path) -> int:
    """Write a log (events or a table) as Parquet; returns the number of events written."""
    table = events if isinstance(events, pa.Table) else events_to_table(events)
    with ParquetEventWriter(path) as writer:
        writer.write(table)
        return writer.rows


def read_parquet(
    path: str | Path, *, columns: Sequence[str] | None = None, fields: Sequence[str] = ()
) -> pa.Table:
    """A Parquet event log as a table in :data:`SCHEMA`; or, given ``columns``, only those
    columns and the ``fields`` of ``other_info`` (as columns of their own, read without the
    rest of the file)."""
    selected = None if columns is None else [*columns, *(f"other_info.{name}" for name in fields)]
    try:
        table = pq.read_table(path, columns=selected)
    except (OSError, pa.ArrowException, KeyError) as exc:
        raise EventTableError(f"{path}: not a readable Parquet event log: {exc}") from None
    return table if columns is not None else conform(table, str(path))


def labels(column: pa.ChunkedArray | pa.Array) -> tuple[np.ndarray, list[str]]:
    """A dictionary column as (codes, labels): ``codes`` (n,) int64 into one list of labels."""
    if isinstance(column, pa.ChunkedArray):
        column = column.unify_dictionaries().combine_chunks()
    combined = column if pa.types.is_dictionary(column.type) else column.dictionary_encode()
    codes = combined.indices.to_numpy(zero_copy_only=False).astype(np.int64)
    return codes, combined.dictionary.to_pylist()


# --------------------------------------------------------------------------- one log, one format
#: The event log's file formats: Parquet (columns), CSV (the deployed columns), JSON lines.
LOG_FORMATS = ("parquet", "csv", "jsonl")
#: Logs of studies with more children than this are written as Parquet by default.
PARQUET_ABOVE_STUDENTS = 1_000


def default_log_format(n_students: int) -> str:
    """CSV (the deployed tutor's format) for a small study, Parquet for a large one."""
    return "parquet" if n_students > PARQUET_ABOVE_STUDENTS else "csv"


class EventLogWriter:
    """An event log written piece by piece in one format (``events.<format>`` by convention).

    :meth:`write` takes an event table or events; ``seconds`` adds up the time spent writing.
    """

    def __init__(self, path: str | Path, log_format: str) -> None:
        if log_format not in LOG_FORMATS:
            raise ValueError(
                f"The 'log_format' of an event log must be one of {', '.join(LOG_FORMATS)}. Got "
                f"{log_format!r} instead."
            )
        self.path = Path(path)
        self.log_format = log_format
        self.rows = 0
        self.seconds = 0.0
        self._parquet = ParquetEventWriter(self.path) if log_format == "parquet" else None
        self._text = None if self._parquet is not None else self.path.open("w", newline="")
        if self._text is not None and log_format == "csv":
            write_csv((), self._text)

    def write(self, events: pa.Table | Iterable[Event]) -> None:
        started = time.perf_counter()
        if self._parquet is not None:
            table = events if isinstance(events, pa.Table) else events_to_table(events)
            self._parquet.write(table)
            self.rows += table.num_rows
        else:
            assert self._text is not None
            items = list(table_to_events(events) if isinstance(events, pa.Table) else events)
            if self.log_format == "csv":
                csv_rows(items, self._text)
            else:
                write_jsonl(items, self._text)
            self.rows += len(items)
        self.seconds += time.perf_counter() - started

    def close(self) -> None:
        if self._parquet is not None:
            self._parquet.close()
        if self._text is not None:
            self._text.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def log_path(directory: str | Path, log_format: str) -> Path:
    """Where a study directory keeps its log in ``log_format``: ``events.<format>``."""
    return Path(directory) / f"events.{log_format}"


def read_log(path: str | Path) -> pa.Table:
    """A log file (``.parquet``, ``.csv`` or ``.jsonl``) as an event table."""
    path = Path(path)
    if path.suffix == ".parquet":
        return read_parquet(path)
    with open_events(path) as events:  # streamed: one batch of events in memory at a time
        tables = []
        while batch := list(itertools.islice(events, _BATCH_ROWS)):
            tables.append(events_to_table(batch))
    return pa.concat_tables(tables) if tables else events_to_table(())
