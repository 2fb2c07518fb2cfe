"""Print the table of monitor options of docs/monitors.md ("Options"), from the declarations.

PYTHONPATH=src python benchmarks/options_table.py
"""

from __future__ import annotations

import collide.monitors  # noqa: F401  (registers every monitor and its options)
from collide.monitors.optiontypes import OPTION_TYPES


def main() -> None:
    rows: dict[tuple[str, str, str], list[str]] = {}
    for owner, cls in sorted(OPTION_TYPES.items()):
        for key, default, text in cls.describe():
            rows.setdefault((key, default.replace("|", ", "), text), []).append(owner)
    print("| key | values (default) | what | monitors |")
    print("|---|---|---|---|")
    for (key, default, text), owners in sorted(rows.items()):
        print(f"| `{key}` | {default or '–'} | {text} | {', '.join(owners)} |")


if __name__ == "__main__":
    main()
