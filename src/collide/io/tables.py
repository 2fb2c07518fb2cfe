"""Tables (CSV) -> Recording (work in progress)."""

from __future__ import annotations

from typing import Any

from collide.errors import LogReadError


class TableSource:
    format = "csv"

    def __init__(self, path: str) -> None:
        self.path = path
        self.metadata: dict[str, dict[str, str]] = {}
        self.warnings: list[str] = []


def read_table(source: TableSource, *args: Any) -> Any:
    raise LogReadError(f"{source.path}: CSV reading is not implemented yet")
