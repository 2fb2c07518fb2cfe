"""`collide analyze`: detection, isolation and (when known) scoring of one or more logs."""

from __future__ import annotations

from collide.cli.app import app


@app.command()
def analyze() -> None:
    """Detect collisions in a log (work in progress)."""
