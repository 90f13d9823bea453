"""Helpers shared by the CLI commands."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from atpomdp.domain import ParamsError, build_model, load_params
from atpomdp.pomdp.cassandra import DEFAULT_MAX_ENTRIES
from atpomdp.pomdp.model import ModelValidationError, TabularPOMDP
from atpomdp.pomdp.sparse import SparsePOMDP

if TYPE_CHECKING:
    from atpomdp.pomdp.solvers import BoundsSnapshot

console = Console()
err_console = Console(stderr=True)


def fail(message: str) -> typer.Exit:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False)
    return typer.Exit(code=2)


#: Upper bounds of the CLI's numeric options: a solve of at most a week, sessions of at most a day.
MAX_TIME_LIMIT_S = 7 * 24 * 3600.0
MAX_SESSION_MINUTES = 24 * 60.0


def positive(upper: float = math.inf) -> Callable[[float | None], float | None]:
    """A typer callback accepting a finite number in (0, ``upper``] (``nan`` and ``inf`` are
    not)."""

    def check(value: float | None) -> float | None:
        if value is not None and not (math.isfinite(value) and 0 < value <= upper):
            bound = "" if math.isinf(upper) else f" and at most {upper:g}"
            raise typer.BadParameter(f"must be a finite number above 0{bound}; got {value}")
        return value

    return check


def writable_file(path: Path) -> None:
    """Fail now, before any long work, when ``path`` cannot be written (its folder is missing or
    read-only, or it is a folder); leaves no file behind when it did not exist."""
    if path.is_dir():
        raise fail(f"--out {path} is a folder; give a file name")
    existed = path.exists()
    try:
        with path.open("ab"):
            pass
    except OSError as exc:
        raise fail(f"--out {path} cannot be written: {exc.strerror or exc}") from None
    if not existed:
        path.unlink()


def load_model(
    params: str | None, pomdp: Path | None, max_entries: int = DEFAULT_MAX_ENTRIES
) -> TabularPOMDP | SparsePOMDP:
    """The model named by ``--params PRESET_OR_FILE`` or ``--pomdp FILE`` (exactly one).

    A file ending in ``.pomdpx`` is read as the factored XML format, into a sparse model; any
    other file as a Cassandra ``.pomdp`` text. ``max_entries`` is the readers' limit on any
    one table or matrix the file makes them build.
    """
    if (params is None) == (pomdp is None):
        raise fail("give exactly one of --params PRESET_OR_FILE or --pomdp FILE")
    try:
        if pomdp is not None:
            from atpomdp.pomdp.cassandra import PomdpFormatError, read_pomdp
            from atpomdp.pomdp.pomdpx import read_pomdpx

            read = read_pomdpx if pomdp.suffix.lower() == ".pomdpx" else read_pomdp
            try:
                return read(pomdp, max_entries=max_entries)
            except (PomdpFormatError, OSError) as exc:
                raise fail(_with_option(str(exc))) from None
        return build_model(load_params(params))  # type: ignore[arg-type]
    except (ParamsError, ModelValidationError) as exc:
        raise fail(str(exc)) from None


def dense_model(
    model: TabularPOMDP | SparsePOMDP, source: Path | None, max_entries: int
) -> TabularPOMDP:
    """``model`` with dense arrays, for the commands that need them; a sparse model whose
    dense T (A x S x S) would have more than ``max_entries`` entries is refused."""
    if isinstance(model, TabularPOMDP):
        return model
    entries = model.n_actions * model.n_states**2
    if entries > max_entries:
        raise fail(
            f"{source}: this needs the model as dense arrays, and its T would have "
            f"{model.n_actions} x {model.n_states} x {model.n_states} = {entries:,} entries, "
            f"more than --max-entries {max_entries:,}"
        )
    return model.to_tabular()


def _with_option(message: str) -> str:
    """A reader's size-limit message, told in the command line's terms."""
    return message.replace("pass a larger max_entries", "give a larger --max-entries")


class SolveProgress:
    """A rich progress bar over the time limit, showing the bounds at b0 as they tighten."""

    def __init__(self, time_limit: float) -> None:
        self.time_limit = time_limit
        self._progress = Progress(
            TextColumn("[bold]solving"),
            BarColumn(),
            TextColumn("{task.fields[bounds]}"),
            TimeElapsedColumn(),
            console=err_console,
            transient=True,
        )
        self._task = self._progress.add_task("solve", total=time_limit, bounds="")

    def __enter__(self) -> SolveProgress:
        self._progress.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.__exit__(*exc)  # type: ignore[arg-type]

    def __call__(self, snap: BoundsSnapshot) -> None:
        self._progress.update(
            self._task,
            completed=min(snap.seconds, self.time_limit),
            bounds=f"lower {snap.lower:.4f}  upper {snap.upper:.4f}  gap {snap.gap:.4f}",
        )
