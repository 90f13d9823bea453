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
from atpomdp.tutoring.script import CELEBRATE, NOD, POINT, THINK, WAVE
from atpomdp.tutoring.session import ManualClock, Reply, SessionSettings, SystemClock, TutorSession
from atpomdp.tutoring.speed import MAX_ATTEMPT_SECONDS, checked_attempt_seconds
from atpomdp.tutoring.store import StudentRecord

#: Headings of the help activities, in a child's words.
HELP_TITLES = {
    "no-action": "Have another go",
    "think-aloud": "Think out loud",
    "hint": "Hint",
    "worked-example": "Watch how it's done",
    "interactive-tutorial": "Let's solve one together",
    "break": "Tic-tac-toe break",
}
#: The longest input line read; longer lines are refused before being parsed.
MAX_LINE_CHARS = 200
#: What the robot does with each gesture of the script, as a child would say it.
STAGE_DIRECTIONS = {
    WAVE: "waves",
    NOD: "nods",
    POINT: "points",
    THINK: "thinks",
    CELEBRATE: "cheers",
}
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
        raise BadLine(
            "After '@' give the attempt's seconds as a number, for example 16 R 1 @ 12.5."
        )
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
    """Each line the robot says, with what it does as it says it in plain words (a stage
    direction such as ``(nods)``, never the gesture's name in the script)."""
    for u in utterances:
        line = Text("robot: ", style="bold cyan") + Text(u.text)
        direction = STAGE_DIRECTIONS.get(u.gesture or "")
        if direction:
            line += Text(f" ({direction})", style="dim")
        console.print(line)
        voice.say(u.text)


def render_layout(
    layout: dict[str, Any], filled: set[str] | None = None, current: str | None = None
) -> Text:
    """The long division as it is written on paper, in plain characters (no colour needed):
    the quotient above a bar over the dividend, ``divisor )`` before it, and under it each
    step's product with a minus sign and a line below it, then what is left.

    An empty box is ``.``, the box to fill now (``current``) ``?``; ``filled`` limits which
    values are shown (a worked example fills as it is narrated).
    """
    n_rows, n_cols = layout["n_rows"], layout["n_columns"]
    grid = [["  " for _ in range(n_cols)] for _ in range(n_rows)]  # (row, column) -> 2 characters
    for c, digit in enumerate(str(layout["dividend"])):
        grid[1][c] = f" {digit}"
    rules: dict[int, tuple[int, int]] = {}  # row of a product -> the columns its line spans
    for box in layout["boxes"]:
        value = box.get("value")
        show = value is not None and (filled is None or box["id"] in filled)
        blank = "?" if box["id"] == current else "."
        text = str(value).rjust(box["width"]) if show else blank * box["width"]
        first = box["column"] - box["width"] + 1
        for i, ch in enumerate(text):
            if 0 <= first + i < n_cols:
                grid[box["row"]][first + i] = f" {ch}"
        if box["kind"] == "product":
            grid[box["row"]][first] = "-" + grid[box["row"]][first][1]
            rules[box["row"]] = (first, box["column"])
    prefix = f"{layout['divisor']} )"
    pad = " " * len(prefix)
    lines = [pad + "".join(grid[0]), pad + "_" * (2 * n_cols + 1), prefix + "".join(grid[1])]
    for r in range(2, n_rows):
        lines.append(pad + "".join(grid[r]).rstrip())
        if r in rules:
            first, last = rules[r]
            lines.append(pad + "  " * first + "--" * (last - first + 1))
    return Text("\n".join(line.rstrip() for line in lines))


def render_board(cells: list[str | None]) -> Text:
    """The tic-tac-toe board with its empty squares numbered 1-9, as a child counts them."""
    shown = [mark or str(i + 1) for i, mark in enumerate(cells)]
    rows = [" " + " | ".join(shown[3 * r : 3 * r + 3]) for r in range(3)]
    return Text("\n---+---+---\n".join(rows))


def render_help(view: dict[str, Any]) -> None:
    """Draw the help activity the view shows (also after a resume)."""
    help_view = view.get("help")
    if not help_view:
        return
    inner = help_view["view"]
    kind = help_view["action"]
    console.rule(HELP_TITLES.get(kind, "Help"))
    if kind == "break":
        console.print(render_board(inner["cells"]))
        if inner.get("result") is None:
            console.print("Type the number of an empty square (1 to 9) to play.")
        return
    if isinstance(inner.get("text"), str):
        console.print(Text(inner["text"]))
    if isinstance(inner.get("prompt"), str):
        console.print(Text(inner["prompt"]))
    if inner.get("layout"):
        current = inner.get("current_box") if kind == "interactive-tutorial" else None
        console.print(render_layout(inner["layout"], current=current))
    if kind == "interactive-tutorial" and not inner.get("finished"):
        console.print("Type the number for the box with ?.")


def tutor(
    student: str = typer.Option(..., "--student", help="Student id; created if it does not exist."),
    condition: str = typer.Option(
        "pomdp", "--condition", help="pomdp or fixed (for a new student)."
    ),
    db: str = typer.Option(None, "--db", help="SQLite file or database URL (default atpomdp.db)."),
    pretest_level: int = typer.Option(
        1, "--pretest-level", help="Pretest knowledge level 0-3 (new student)."
    ),
    group: str = typer.Option(
        "easy", "--group", help="Difficulty group easy or hard (new student)."
    ),
    params: str = typer.Option("paper", "--params", help="Parameter preset or JSON file."),
    policy_file: Path = typer.Option(
        None, "--policy", help="A saved policy; solved (and cached) if omitted."
    ),
    minutes: float = typer.Option(
        15.0, "--minutes", help="Session length in minutes.", callback=positive(MAX_SESSION_MINUTES)
    ),
    simulated_time: bool = typer.Option(
        False,
        "--simulated-time",
        help="Time moves only by the seconds given with answers (for scripts).",
    ),
    voice: bool = typer.Option(False, "--voice", help="Speak the robot's lines with espeak-ng."),
    show_decisions: bool = typer.Option(
        False,
        "--show-decisions",
        help="Also print, for a researcher, each observation and the help the policy chose.",
    ),
    time_limit: float = typer.Option(
        DEFAULT_TIME_LIMIT,
        "--solve-time",
        help="Solver time limit if solving.",
        callback=positive(MAX_TIME_LIMIT_S),
    ),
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
                db=db,
                params=params,
                policy_file=policy_file,
                settings=SessionSettings(session_minutes=minutes),
                clock=clock,
                time_limit=time_limit,
                progress=progress,
            )
    except (ParamsError, PolicyFileError, ValueError) as exc:
        raise fail(str(exc)) from None
    store = runtime.store
    record = store.get_student(student)
    if record is None:
        record = StudentRecord(
            student,
            condition=condition,  # type: ignore[arg-type]
            pretest_level=pretest_level,
            difficulty_group=group,  # type: ignore[arg-type]
        )
        store.add_student(record)
        console.print(
            f"new student {student!r} ({condition}, pretest level K{pretest_level}, {group} group)"
        )
    session = runtime.engine.open_session(student)
    speaker = Voice(voice)
    console.rule(f"Session {session.session_number}")
    say(session.opening(), speaker)
    render_help(session.view())  # a resumed session shows the help activity that was open
    run_session(session, speaker, clock, show_decisions)


def _show_question(session: TutorSession) -> None:
    view = session.view()
    problem = view["problem"]
    if problem is None:
        return
    if problem["word_text"]:
        console.print(Text(problem["word_text"]))
    console.print(
        Text(
            f"{problem['dividend']} ÷ {problem['divisor']}   (try {view['attempt']} of 3)",
            style="bold",
        )
    )


def run_session(
    session: TutorSession,
    speaker: Voice,
    clock: ManualClock | SystemClock,
    show_decisions: bool = False,
) -> None:
    """Read lines until the session ends or input runs out (the session then stays open)."""
    _show_question(session)
    asked = time.monotonic()
    while session.phase != "ended":
        prompt = "answer> " if session.phase == "answer" else _help_prompt(session)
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
            _report(reply, speaker, show_decisions)
        else:
            before, value = session.view()["help"], _help_value(session, text)
            reply = session.submit_help_input(value)
            _report(reply, speaker, show_decisions, before, int(value) if value.isdigit() else None)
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


def _help_prompt(session: TutorSession) -> str:
    help_view = session.view()["help"]
    return "square> " if help_view is not None and help_view["action"] == "break" else "box> "


def _help_value(session: TutorSession, text: str) -> str:
    """A tic-tac-toe square as the child numbers it (1-9) becomes the board's cell (0-8)."""
    help_view = session.view()["help"]
    if help_view is None or help_view["action"] != "break":
        return text
    if text.isdigit() and 1 <= int(text) <= 9:
        return str(int(text) - 1)
    return "none"  # not a square a child can name: refused with the activity's own words


def _report(
    reply: Reply,
    speaker: Voice,
    show_decisions: bool,
    before: dict[str, Any] | None = None,
    played: int | None = None,
) -> None:
    """Say and draw what the tutor answered; ``before`` is the help shown before the input and
    ``played`` the tic-tac-toe cell the child took, to draw a finished game's last board."""
    if reply.kind == "invalid":
        say(reply.utterances, speaker)
        return
    if show_decisions and reply.observation:
        console.print(f"[dim]observed {reply.observation}[/]")
    if show_decisions and reply.decision is not None:
        d = reply.decision
        console.print(
            f"[dim]tutor chose {d.action.label} (the other condition would choose "
            f"{d.alternative_action.label})[/]"
        )
    utterances = list(reply.utterances)
    if (
        reply.solution is not None
    ):  # the last try was wrong: the answer, said and drawn, before what comes next
        told = next(
            (i for i, u in enumerate(utterances) if u.text.startswith("The answer is")),
            len(utterances) - 1,
        )
        say(utterances[: told + 2], speaker)
        console.rule("The answer")
        console.print(render_layout(reply.solution["layout"]))
        utterances = utterances[told + 2 :]
    say(utterances, speaker)
    if (
        before is not None
        and before["action"] == "break"
        and reply.view.get("help") is None
        and reply.feedback is not None
    ):
        cells = list(before["view"]["cells"])  # the game is over: its final board
        if played is not None:
            cells[played] = before["view"]["child_mark"]
        if reply.feedback.data.get("robot_move") is not None:
            cells[int(reply.feedback.data["robot_move"])] = before["view"]["robot_mark"]
        console.print(render_board(cells))
    render_help(reply.view)
