"""The docs name the scripts that make their tables: every named script, section and option exists.

A doc table of measured numbers sits below "Made by `python benchmarks/SCRIPT.py ...`" (or names
its benchmarks/ command in the text around it). This test reads the docs as text and the scripts
as source (nothing is run or imported), so it is fast.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md"), ROOT / "sample_logs" / "README.md"])
# `python benchmarks/x.py args` or `PYTHONPATH=src python benchmarks/x.py args`, inside backticks
COMMAND = re.compile(r"python (benchmarks/[\w/]+\.py)([^`\n]*)")
MADE_BY = re.compile(r"[Mm]ade by `(?:PYTHONPATH=src )?python benchmarks/([\w/]+\.py)")


def _commands() -> list[tuple[str, str, str]]:
    """(doc, script, arguments) of every benchmarks/ command a doc names."""
    out = []
    for doc in DOCS:
        for m in COMMAND.finditer(doc.read_text()):
            out.append((str(doc.relative_to(ROOT)), m.group(1), m.group(2).strip()))
    return out


def _sections() -> set[str]:
    """The keys of benchmarks/doc_tables.py's SECTIONS, read from its source."""
    tree = ast.parse((ROOT / "benchmarks" / "doc_tables.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id == "SECTIONS":
            assert isinstance(node.value, ast.Dict)
            return {k.value for k in node.value.keys if isinstance(k, ast.Constant) and isinstance(k.value, str)}
    raise AssertionError("benchmarks/doc_tables.py has no SECTIONS")


def test_the_docs_name_benchmark_commands() -> None:
    made_by = [m for doc in DOCS for m in MADE_BY.finditer(doc.read_text())]
    assert len(made_by) >= 10, "the docs' generated tables lost their 'Made by' lines"


@pytest.mark.parametrize(("doc", "script", "args"), _commands())
def test_every_named_benchmark_exists_with_its_options(doc: str, script: str, args: str) -> None:
    path = ROOT / script
    assert path.is_file(), f"{doc} names `python {script}`, which does not exist"
    source = path.read_text()
    for flag in re.findall(r"(?<![\w-])--[a-z][\w-]*", args):
        assert f'"{flag}"' in source, f"{doc}: `python {script} {args}`: {script} has no option {flag}"
    if script == "benchmarks/doc_tables.py":
        words = [a for a in args.split() if not a.startswith("-")]
        scripts = [w for w in words if w.endswith(".py")]  # --write SCRIPT.py: a script it regenerates
        assert all((ROOT / "benchmarks" / w).is_file() for w in scripts), f"{doc}: no benchmarks/{scripts}"
        unknown = [w for w in words if w not in _sections() and w not in scripts]
        assert not unknown, f"{doc}: doc_tables.py has no section {unknown} (it has {sorted(_sections())})"


def test_every_made_by_line_is_followed_by_a_table() -> None:
    """A 'Made by' line has its table below it, in the same section (before the next heading)."""
    for doc in DOCS:
        lines = doc.read_text().split("\n")
        for i, line in enumerate(lines):
            if not MADE_BY.search(line):
                continue
            rest = lines[i + 1 :]
            end = next((k for k, x in enumerate(rest) if x.startswith("#")), len(rest))
            assert any(x.startswith("|") for x in rest[:end]), f"{doc.name}:{i + 1}: 'Made by' without a table below"
