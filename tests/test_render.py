"""cli/render.py draws every rich table from the data the core returns (issue 12, item 4)."""

from __future__ import annotations

import ast
from pathlib import Path

from rich.console import Console

from collide.calibration import HeldOut, RocRow
from collide.cli.render import holdout_table, roc_table
from collide.scoring import Score

SRC = Path(__file__).resolve().parents[1] / "src" / "collide"


def _text(renderable: object, width: int = 120) -> str:
    console = Console(width=width, record=True, color_system=None)
    console.print(renderable)
    return console.export_text()


def test_only_the_render_module_builds_rich_tables():
    builders = []
    for path in sorted(SRC.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        names = {a.asname or a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == "rich.table"
                 for a in n.names if a.name == "Table"}  # fmt: skip
        for node in ast.walk(tree):
            call = isinstance(node, ast.Call)
            if (call and isinstance(node.func, ast.Name) and node.func.id in names) or (
                call and isinstance(node.func, ast.Attribute) and node.func.attr == "Table"
            ):
                builders.append(str(path.relative_to(SRC)))
    assert builders and set(builders) == {"cli/render.py"}, sorted(set(builders))


def test_held_out_table_tells_a_log_without_contacts_from_one_without_ground_truth():
    scored = HeldOut("m", "free.mcap", 0.3, 1, Score(false=1, free_min=0.5), truth=True)
    unlabelled = HeldOut("m", "plain.csv", 0.3, 2, Score(false=2, free_min=0.5), truth=False)
    text = _text(holdout_table([scored, unlabelled], 0.3))
    free, plain = (next(line for line in text.splitlines() if log in line) for log in ("free.mcap", "plain.csv"))
    assert "0/0" in free and "2.00" in free  # 1 false event in half a minute
    assert "0/0" not in plain and "–" in plain and "4.00" in plain


def test_roc_table_reads_the_pooled_score():
    a = Score(detected=2, missed=0, delays_s=(0.01, 0.03), free_min=1.0)
    b = Score(detected=1, missed=1, false=1, delays_s=(0.02,), free_min=1.0)
    row = RocRow("momentum", 0.3, Score.pooled([a, b]), in_sample=False)
    line = next(x for x in _text(roc_table([row], 0.3)).splitlines() if "momentum" in x)
    cells = [c.strip() for c in line.strip("│ ").split("│")]
    assert cells == ["momentum", "0.3*", "3/4", "75%", "1", "0.50", "20", "28"]
