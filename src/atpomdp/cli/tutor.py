"""``atpomdp tutor``: a real tutoring session in the terminal.

The robot's lines are printed (and spoken with ``espeak-ng`` when ``--voice`` is given and it
is installed), the long-division box structures drawn, tic-tac-toe played by cell number and
answers typed. Everything is read from standard input, so a session can be scripted: an answer
line may end in ``@ SECONDS`` to say how long the attempt took (otherwise the time between
prompt and answer is used).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import typer
from rich.table import Table
from rich.text import Text

from atpomdp.cli.common import (
    MAX_SESSION_MINUTES,
    MAX_TIME_LIMIT_S,
    SolveProgress,
    console,
    fail,
    positive,
)
from atpomdp.domain import ParamsError
from atpomdp.domain.solved import DEFAULT_TIME_LIMIT
from atpomdp.pomdp.policy import PolicyFileError
from atpomdp.runtime import build_runtime
from atpomdp.tutoring.actions import Utterance
from atpomdp.tutoring.session import ManualClock, Reply, SessionSettings, SystemClock, TutorSession
from atpomdp.tutoring.speed import MAX_ATTEMPT_SECONDS, checked_attempt_seconds
from atpomdp.tutoring.store import StudentRecord

#: The longest input line read; longer lines are refused before being parsed.
MAX_LINE_CHARS = 200
_TIMED = re.compile(r"(?P<answer>[^@]*)@\s*(?P<seconds>[0-9]+(?:\.[0-9]+)?)\s*")


class BadLine(ValueError):
    """An input line the terminal tutor cannot take; the message says how to type it."""


def parse_answer_line(line: str) -> tuple[str, float | None]:
    """The answer text and, when the line ends in ``@ SECONDS``, the attempt's seconds
    (checked against the tutor's bound on attempt times)."""
    if len(line) > MAX_LINE_CHARS:
        raise BadLine(f"That line is too long (over {MAX_LINE_CHARS} characters).")
    if "@" not in line:
        return line.strip(), None
    timed = _TIMED.fullmatch(line.strip())
    if timed is None:
        raise BadLine("After '@' give the attempt's seconds as a number, for example 16 R 1 @ 12.5.")
    try:
        seconds = checked_attempt_seconds(float(timed.group("seconds")))
    except ValueError as exc:
        raise BadLine(str(exc)) from None
    return timed.group("answer").strip(), seconds


class Voice:
    """Speaks utterances with espeak-ng when asked to and available."""

    def __init__(self, enabled: bool) -> None:
        self.command = shutil.which("espeak-ng") if enabled else None
        if enabled and self.command is None:
            console.print("[yellow]--voice: espeak-ng is not installed; showing text only[/]")

    def say(self, text: str) -> None:
        if self.command:
            subprocess.run([self.command, text], check=False, capture_output=True)


def say(utterances: list[Utterance], voice: Voice) -> None:
    for u in utterances:
        gesture = f" [dim]({u.gesture})[/]" if u.gesture else ""
        console.print(Text("robot: ", style="bold cyan") + Text(u.text), end="")
        console.print(gesture)
        voice.say(u.text)


def render_layout(layout: dict[str, Any], filled: set[str] | None = None) -> Table:
    """The long-division box structure: quotient on top, divisor ) dividend, then the steps.

    ``filled`` limits which box values are shown (a worked example fills as it is narrated).
    """
    n_rows, n_cols = layout["n_rows"], layout["n_columns"]
    grid = [["  " for _ in range(n_cols)] for _ in range(n_rows)]
    for c, digit in enumerate(str(layout["dividend"])):
        grid[1][c] = f" {digit}"
    for box in layout["boxes"]:
        value = box.get("value")
        show = value is not None and (filled is None or box["id"] in filled)
        text = str(value).rjust(box["width"]) if show else "□" * box["width"]
        for i, ch in enumerate(text):
            col = box["column"] - box["width"] + 1 + i
            if 0 <= col < n_cols:
                grid[box["row"]][col] = f" {ch}"
    table = Table(show_header=False, show_edge=False, box=None, padding=0)
    table.add_column(justify="right")
    table.add_column()
    for r, row in enumerate(grid):
        prefix = f"{layout['divisor']} )" if r == 1 else ""
        line = "".join(row)
        table.add_row(prefix, Text(line, style="underline" if r == 1 else ""))
    return table


def render_help(view: dict[str, Any]) -> None:
    help_view = view.get("help")
    if not help_view:
        return
    inner = help_view["view"]
    kind = help_view["action"]
    console.rule(f"help: {kind}")
    if kind == "break":
        cells = [c or str(i) for i, c in enumerate(inner["cells"])]
        for r in range(3):
            console.print("   " + " | ".join(cells[3 * r : 3 * r + 3]))
        if inner.get("result") is None:
            console.print("[dim]type a cell number (0-8) to play[/]")
        return
    if "text" in inner and isinstance(inner["text"], str):
        console.print(inner["text"])
    if "prompt" in inner:
        console.print(inner["prompt"])
    if "layout" in inner:
        console.print(render_layout(inner["layout"]))
    if kind == "interactive-tutorial" and not inner.get("finished"):
        console.print(f"[dim]type the number for box {inner.get('current_box')}[/]")


def tutor(
    student: str = typer.Option(..., "--student", help="Student id; created if it does not exist."),
    condition: str = typer.Option("pomdp", "--condition", help="pomdp or fixed (for a new student)."),
    db: str = typer.Option(None, "--db", help="SQLite file or database URL (default atpomdp.db)."),
    pretest_level: int = typer.Option(1, "--pretest-level", help="Pretest knowledge level 0-3 (new student)."),
    group: str = typer.Option("easy", "--group", help="Difficulty group easy or hard (new student)."),
    params: str = typer.Option("paper", "--params", help="Parameter preset or JSON file."),
    policy_file: Path = typer.Option(None, "--policy", help="A saved policy; solved (and cached) if omitted."),
    minutes: float = typer.Option(15.0, "--minutes", help="Session length in minutes.", callback=positive(MAX_SESSION_MINUTES)),
    simulated_time: bool = typer.Option(
        False, "--simulated-time", help="Time moves only by the seconds given with answers (for scripts)."
    ),
    voice: bool = typer.Option(False, "--voice", help="Speak the robot's lines with espeak-ng."),
    time_limit: float = typer.Option(DEFAULT_TIME_LIMIT, "--solve-time", help="Solver time limit if solving.", callback=positive(MAX_TIME_LIMIT_S)),
) -> None:
    """Run a tutoring session in the terminal (answers and moves from standard input)."""
    if condition not in ("pomdp", "fixed"):
        raise fail(f"--condition must be pomdp or fixed; got {condition!r}")
    if group not in ("easy", "hard"):
        raise fail(f"--group must be easy or hard; got {group!r}")
    if not 0 <= pretest_level <= 3:
        raise fail(f"--pretest-level must be 0..3; got {pretest_level}")
    clock = ManualClock(int(time.time() * 1000)) if simulated_time else SystemClock()
    try:
        with SolveProgress(time_limit) as progress:
            runtime = build_runtime(
                db=db, params=params, policy_file=policy_file, settings=SessionSettings(session_minutes=minutes),
                clock=clock, time_limit=time_limit, progress=progress,
            )
    except (ParamsError, PolicyFileError, ValueError) as exc:
        raise fail(str(exc)) from None
    store = runtime.store
    record = store.get_student(student)
    if record is None:
        record = StudentRecord(student, condition=condition, pretest_level=pretest_level, difficulty_group=group)  # type: ignore[arg-type]
        store.add_student(record)
        console.print(f"new student {student!r} ({condition}, pretest level K{pretest_level}, {group} group)")
    session = runtime.engine.open_session(student)
    speaker = Voice(voice)
    console.rule(f"session {session.session_number} for {student} ({record.condition})")
    say(session.opening(), speaker)
    run_session(session, speaker, clock)


def _show_question(session: TutorSession) -> None:
    view = session.view()
    problem = view["problem"]
    if problem is None:
        return
    left = session.time_left_s()
    console.print(
        f"[bold]problem {problem['id']}[/] (level {problem['level']}), attempt {view['attempt']}, "
        f"{left / 60:.1f} min left: [bold]{problem['expression']}[/]"
    )
    if problem["word_text"]:
        console.print(problem["word_text"])


def run_session(session: TutorSession, speaker: Voice, clock: ManualClock | SystemClock) -> None:
    """Read lines until the session ends or input runs out (the session then stays open)."""
    _show_question(session)
    asked = time.monotonic()
    while session.phase != "ended":
        prompt = "answer> " if session.phase == "answer" else "help> "
        console.print(prompt, end="")
        line = _read_line()
        if line is None:
            console.print("\n[dim]input ended; the session stays open and resumes next time[/]")
            return
        text = line.strip()
        if text.lower() == "quit":
            console.print("[dim]leaving; the session stays open and resumes next time[/]")
            return
        if text.lower() == "end":
            reply = session.end("ended by the tutor's user")
            say(reply.utterances, speaker)
            break
        if session.phase == "answer":
            try:
                text, given = parse_answer_line(text)
            except BadLine as exc:
                console.print(f"[yellow]{exc}[/]", highlight=False)
                continue
            seconds = min(time.monotonic() - asked, MAX_ATTEMPT_SECONDS) if given is None else given
            if isinstance(clock, ManualClock):
                clock.advance(seconds)
            reply = session.submit_answer(text, seconds)
        else:
            reply = session.submit_help_input(text)
        _report(reply, speaker)
        if reply.kind != "invalid" and session.phase == "answer":
            _show_question(session)
            asked = time.monotonic()
    console.rule("session over")


def _read_line() -> str | None:
    """The next input line (``None`` at the end), read in bounded memory: of a line longer than
    :data:`MAX_LINE_CHARS` only the start is kept (and then refused), the rest skipped."""
    line = sys.stdin.readline(MAX_LINE_CHARS + 1)
    if not line:
        return None
    if len(line) > MAX_LINE_CHARS and not line.endswith("\n"):
        while (rest := sys.stdin.readline(1 << 16)) and not rest.endswith("\n"):
            pass
    return line


def _report(reply: Reply, speaker: Voice) -> None:
    if reply.kind == "invalid":
        say(reply.utterances, speaker)
        return
    if reply.observation:
        console.print(f"[dim]observed {reply.observation}[/]")
    if reply.decision is not None:
        d = reply.decision
        console.print(f"[dim]tutor chose {d.action.label} (the other condition would choose {d.alternative_action.label})[/]")
    say(reply.utterances, speaker)
    render_help(reply.view)
