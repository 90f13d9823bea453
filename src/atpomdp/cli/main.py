"""Entry point: ``atpomdp COMMAND``.

Each command's module is imported only when that command runs (or when ``--help`` lists the
commands), so ``atpomdp study simulate`` does not import the web stack, the database layer or
the fitting, and neither do the worker processes it spawns (which import this module again).
"""

from __future__ import annotations

import importlib
from typing import Any

import typer
from typer.core import TyperGroup

from atpomdp import __version__

#: Each command: the module that defines it and its name there (a Typer app or a function),
#: in the order ``--help`` lists them.
COMMANDS: dict[str, tuple[str, str]] = {
    "solve": ("atpomdp.cli.solve", "solve"),
    "demo": ("atpomdp.cli.demo", "demo"),
    "tutor": ("atpomdp.cli.tutor", "tutor"),
    "serve": ("atpomdp.cli.serve", "serve"),
    "export": ("atpomdp.cli.export", "export"),
    "fit": ("atpomdp.cli.fit", "fit"),
    "model": ("atpomdp.cli.model", "app"),
    "study": ("atpomdp.cli.study", "app"),
    "admin": ("atpomdp.cli.admin", "app"),
    "robot": ("atpomdp.cli.robot", "app"),
}


class LazyCommands(TyperGroup):
    """The top-level group: a command of :data:`COMMANDS` is built from its module on first
    use."""

    def list_commands(self, ctx: Any) -> list[str]:
        return [*COMMANDS, *super().list_commands(ctx)]

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        if cmd_name not in COMMANDS:
            return super().get_command(ctx, cmd_name)
        module, attribute = COMMANDS[cmd_name]
        target = getattr(importlib.import_module(module), attribute)
        if isinstance(target, typer.Typer):
            command: Any = typer.main.get_group(target)  # a group even with one command
        else:
            single = typer.Typer(add_completion=False)
            single.command(cmd_name)(target)
            command = typer.main.get_command(single)
        command.name = cmd_name
        return command


app = typer.Typer(
    cls=LazyCommands,
    help="Personalised robot tutoring with the Assistive Tutor POMDP (AT-POMDP).",
    no_args_is_help=True,
    add_completion=False,
)


@app.callback()
def main() -> None:
    # A callback keeps the app a group of commands (with one registered here, typer would
    # otherwise run it as the whole program).
    pass


@app.command("version")
def version() -> None:
    """Print the version."""
    typer.echo(__version__)


if __name__ == "__main__":
    app()
