"""collide's command line. Each command lives in its own module and registers on `app` when imported.

`app` (collide.cli.base's Typer application) comes from here with every command registered:
getting it imports them all. The console script `main` imports only the module of the command it
runs (every one for --help, no command or a name it does not know), so `collide analyze` does
not load what calibrate-threshold, compare or simulate need.

This package is the only place that prints, exits, or reads configuration files.
"""

from __future__ import annotations

import gc
import sys
from importlib import import_module
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import typer

# command name -> the module (in this package) that registers it
COMMANDS = {
    "analyze": "analyze",
    "calibrate-threshold": "calibrate",
    "compare": "compare",
    "info": "info",
    "simulate": "simulate",
}


def load_commands(names: list[str] | None = None) -> typer.Typer:
    """The app with the named commands registered (None: every command)."""
    from collide.cli import base

    for name in COMMANDS if names is None else names:
        import_module(f"collide.cli.{COMMANDS[name]}")
    return base.app


def __getattr__(name: str) -> object:
    if name == "app":  # from collide.cli import app: the whole command line
        return load_commands()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main() -> None:
    """Console-script entry point: the command named on the command line, then Typer (which exits)."""
    # the global options before a command are flags (--quiet, --verbose, --version), so the first
    # word that is not an option is the command
    word = next((a for a in sys.argv[1:] if not a.startswith("-")), None)
    # The imports' objects live as long as the process: the cyclic garbage collector need not walk
    # them while the imports run, nor at the command's full collections, nor again at the
    # interpreter's exit. After the command its garbage is collected (finalizers run as at an exit)
    # and what is left is frozen too. Frozen objects are still freed by reference counting.
    # `collide analyze` of a 600k-sample log: the exit after the command ~120 -> ~45 ms, the import's
    # ~96 young collections (~25 ms) and the command's full one (16-33 ms) gone.
    gc.disable()
    try:
        load_commands([word] if word is not None and word in COMMANDS else None)
    finally:
        gc.freeze()
        gc.enable()
    from collide.cli import base

    try:
        base.main()
    finally:
        gc.collect()
        gc.freeze()


__all__ = ["COMMANDS", "app", "load_commands", "main"]
