"""Rich tables of the benchmark scripts as GitHub markdown, for the docs (`--markdown`)."""

from __future__ import annotations

from rich.table import Table
from rich.text import Text


def _plain(x: object) -> str:
    """The text of a cell or title without rich markup, '|' escaped, on one line."""
    text = x.plain if isinstance(x, Text) else Text.from_markup(str(x)).plain
    return text.replace("|", "\\|").replace("\n", " ")


def markdown(table: Table) -> str:
    """The table as markdown: its title in italics, then header, alignment and rows."""
    columns = table.columns
    lines = [f"*{_plain(table.title)}*", ""] if table.title else []
    lines.append("| " + " | ".join(_plain(c.header) for c in columns) + " |")
    lines.append("|" + "---|" * len(columns))
    for row in zip(*(list(c.cells) for c in columns), strict=True):
        lines.append("| " + " | ".join(_plain(x) for x in row) + " |")
    return "\n".join(lines)
