"""The event log schema and its exports in the deployed tutor's CSV columns and JSON lines."""

from __future__ import annotations

import csv
import io
import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from atpomdp.tutoring.events import (
    CSV_COLUMNS,
    MAX_LINE_CHARS,
    Event,
    EventLogError,
    EventType,
    read_csv,
    read_jsonl,
    write_csv,
    write_jsonl,
)

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**9), 10**9)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=12,
)
events = st.builds(
    Event,
    student_id=st.text(min_size=1, max_size=12).filter(lambda s: s.strip() == s and "\r" not in s),
    condition=st.sampled_from(["pomdp", "fixed"]),
    session_number=st.integers(0, 20),
    timestamp_ms=st.integers(0, 2**53),
    type=st.sampled_from(list(EventType)),
    problem_id=st.none()
    | st.text(min_size=1, max_size=10).filter(lambda s: s.strip() == s and "\r" not in s),
    data=st.dictionaries(st.text(max_size=8), json_values, max_size=5),
)


def test_csv_has_the_deployed_tutors_columns() -> None:
    out = io.StringIO()
    write_csv(
        [
            Event(
                "p1",
                "pomdp",
                2,
                1234,
                EventType.ATTEMPT_WRONG,
                "L1-0003",
                {"answer": "7", "seconds": 12.5},
            )
        ],
        out,
    )
    rows = list(csv.reader(io.StringIO(out.getvalue())))
    assert (
        tuple(rows[0])
        == CSV_COLUMNS
        == (
            "participant_id",
            "condition",
            "session",
            "timestamp",
            "question_id",
            "type",
            "other_info",
        )
    )
    assert rows[1][:6] == ["p1", "pomdp", "2", "1234", "L1-0003", "attempt_wrong"]
    assert json.loads(rows[1][6]) == {"answer": "7", "seconds": 12.5}


@given(st.lists(events, max_size=8))
def test_csv_and_jsonl_round_trip(log: list[Event]) -> None:
    for write, read in ((write_csv, read_csv), (write_jsonl, read_jsonl)):
        out = io.StringIO()
        write(log, out)
        assert list(read(io.StringIO(out.getvalue()))) == log


def test_bad_rows_name_the_line() -> None:
    text = (
        ",".join(CSV_COLUMNS)
        + "\np1,pomdp,1,10,,attempt_right,{}\np1,pomdp,x,10,,attempt_right,{}\n"
    )
    with pytest.raises(EventLogError, match=r"log.csv, line 3, field 'session'"):
        list(read_csv(io.StringIO(text), origin="log.csv"))
    with pytest.raises(EventLogError, match="missing columns"):
        list(read_csv(io.StringIO("participant_id,condition\n"), origin="log.csv"))
    with pytest.raises(EventLogError, match=r"log.jsonl, line 2, field 'type'"):
        list(
            read_jsonl(
                io.StringIO(
                    '{"student_id": "a", "condition": "pomdp", "session_number": 1, '
                    '"timestamp_ms": 1, "type": "observation"}\n{"type": "nope"}\n'
                ),
                origin="log.jsonl",
            )
        )


@pytest.mark.parametrize(
    ("body", "where"),
    [
        (
            b"p1,pomdp,1," + b"9" * 5000 + b",,attempt_right,{}\n",
            r"log.csv, line 2, field 'timestamp'",
        ),
        (
            b"p1,pomdp,1,10,,attempt_right,{}\np\xff1,pomdp,1,10,,attempt_right,{}\n",
            r"log.csv, line 3: not UTF-8",
        ),
        (
            b'p1,pomdp,1,10,,attempt_right,"' + b'{""a"":' * 100 + b"1" + b"}" * 100 + b'"\n',
            r"log.csv, line 2, field 'other_info': nested more than 64",
        ),
        (b"p1,pomdp,1,10,,attempt_right,{}\np1,pomdp\n", r"log.csv, line 3: 7 fields expected"),
        (
            b"p1,pomdp,1,10,,attempt_right,[1]\n",
            r"log.csv, line 2, field 'other_info': must be a JSON object",
        ),
    ],
)
def test_malformed_csv_logs_are_an_event_log_error_naming_line_and_field(
    body: bytes, where: str
) -> None:
    header = ",".join(CSV_COLUMNS).encode() + b"\n"
    with pytest.raises(EventLogError, match=where):
        list(read_csv(io.BytesIO(header + body), origin="log.csv"))


def test_an_overlong_jsonl_line_is_refused_without_reading_it_whole() -> None:
    with pytest.raises(EventLogError, match=r"log.jsonl, line 1: longer than"):
        list(read_jsonl(io.BytesIO(b'{"a": "' + b"x" * (MAX_LINE_CHARS + 10)), origin="log.jsonl"))
