"""``atpomdp model``: inspect and export models."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path

import numpy as np
import typer

from atpomdp.cli.common import console, dense_model, fail, load_model, writable_file
from atpomdp.pomdp.cassandra import DEFAULT_MAX_ENTRIES
from atpomdp.pomdp.model import TabularPOMDP

app = typer.Typer(
    help="Export the AT-POMDP (or any .pomdp model) to files other tools read.",
    no_args_is_help=True,
)


class ExportFormat(StrEnum):
    pomdp = "pomdp"
    npz = "npz"


def write_npz(model: TabularPOMDP, path: Path) -> None:
    """T (A,S,S'), O (A,S',O), R (A,S,S') averaged over o with O's weights, b0 (S), discount,
    and the label arrays ``states``, ``actions``, ``observations``."""
    np.savez(
        path,
        T=model.T,
        O=model.O,
        R=model.R_ass,
        b0=model.b0,
        discount=np.float64(model.discount),
        states=np.array(model.states),
        actions=np.array(model.actions),
        observations=np.array(model.observations),
    )


@app.command("export")
def export(
    out: Path = typer.Option(..., "--out", help="File to write."),
    params: str = typer.Option(
        None, "--params", help="Parameter preset (paper, variant) or JSON file."
    ),
    pomdp: Path = typer.Option(
        None,
        "--pomdp",
        help="A model file instead of parameters: Cassandra .pomdp, or .pomdpx (factored XML).",
    ),
    fmt: ExportFormat = typer.Option(
        ExportFormat.pomdp, "--format", help="pomdp (Cassandra) or npz (numpy)."
    ),
) -> None:
    """Write the model as a Cassandra .pomdp file or a numpy .npz archive (the file is --out
    exactly; an .npz name must end in .npz)."""
    if fmt is ExportFormat.npz and out.suffix != ".npz":
        raise fail(f"--format npz needs an --out ending in .npz; got {out.name!r}")
    writable_file(out)
    model = dense_model(load_model(params, pomdp), pomdp, DEFAULT_MAX_ENTRIES)
    if fmt is ExportFormat.pomdp:
        from atpomdp.pomdp.cassandra import write_pomdp

        write_pomdp(model, out)
    else:
        write_npz(model, out)
    console.print(
        f"wrote {out} ({model.n_states} states, {model.n_actions} actions, {model.n_observations} "
        "observations)"
    )
