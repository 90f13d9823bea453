"""Entry point: ``atpomdp COMMAND``."""

from __future__ import annotations

import typer

from atpomdp import __version__
from atpomdp.cli import admin, demo, export, fit, model, robot, serve, solve, study, tutor

app = typer.Typer(
    help="Personalised robot tutoring with the Assistive Tutor POMDP (AT-POMDP).",
    no_args_is_help=True,
    add_completion=False,
)
app.add_typer(model.app, name="model")
app.add_typer(study.app, name="study")
app.command("solve")(solve.solve)
app.command("demo")(demo.demo)
app.command("tutor")(tutor.tutor)
app.add_typer(admin.app, name="admin")
app.command("serve")(serve.serve)
app.command("export")(export.export)
app.add_typer(robot.app, name="robot")
app.command("fit")(fit.fit)


@app.command("version")
def version() -> None:
    """Print the version."""
    typer.echo(__version__)


if __name__ == "__main__":
    app()
