"""The Typer application and the error boundary shared by every command."""

from __future__ import annotations

import functools
from typing import Callable, ParamSpec, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from collide.errors import CollideError

app = typer.Typer(
    name="collide",
    help="Replay robot logs through the collision monitors of Haddadin et al. (T-RO 2017).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

console = Console()
err_console = Console(stderr=True)

P = ParamSpec("P")
R = TypeVar("R")


def handles_errors(fn: Callable[P, R]) -> Callable[P, R]:
    """Turn a CollideError into one line on stderr and exit code 1; anything else propagates."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return fn(*args, **kwargs)
        except CollideError as err:
            err_console.print(f"[bold red]error:[/] {escape(str(err))}", highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None

    return wrapper


def warn(message: str) -> None:
    """Print one warning line on stderr."""
    err_console.print(f"[yellow]warning:[/] {escape(message)}", highlight=False, soft_wrap=True)


def main() -> None:
    """Console-script entry point (Typer exits with the command's code)."""
    app(prog_name="collide")
