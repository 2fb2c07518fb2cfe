"""The quick tier of the issue-15 fuzz campaign (tools/fuzz.py runs >= 10,000 cases by hand).

A fixed seed draws 200 cases of the in-process classes (byte mutations of MCAP, bag, rosbag2,
CSV, TOML and JSON; semantic MCAPs; odd options; simulate) and runs each through the CLI with
the campaign's own crash checks: no traceback or foreign exception, exit code 0-3, inputs
unchanged, outputs complete or absent, no temp file left.
"""

from __future__ import annotations

import importlib.util
import random
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools" / "fuzz.py"
CASES = 200
SEED = 15
IN_PROCESS = {"mcap_bytes", "bag_bytes", "rosbag2_bytes", "csv_bytes", "toml_bytes", "json_bytes", "semantic",
              "options", "simulate"}  # fmt: skip


def _fuzz():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("collide_fuzz", TOOLS)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["collide_fuzz"] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_quick_fuzz_tier_has_no_crash(tmp_path: Path) -> None:
    fuzz = _fuzz()
    seeds = fuzz.build_seeds(tmp_path / "seeds")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    dev = fuzz.private_devices(tmp_path / "dev")
    rng = random.Random(SEED)
    crashes: list[str] = []
    ran: dict[str, int] = {}
    for i in range(CASES * 2):
        case = fuzz.make_case(i, rng, seeds, scratch, dev, None)
        if case.klass not in IN_PROCESS:
            continue
        res = fuzz.run_in_worker(case)
        ran[case.klass] = ran.get(case.klass, 0) + 1
        crashes += [f"{case.klass}: {c} :: {' '.join(case.argv)}" for c in res["crash"]]
        if res["seconds"] > 30:
            crashes.append(f"{case.klass}: {res['seconds']:.0f} s :: {' '.join(case.argv)}")
        if sum(ran.values()) >= CASES:
            break
    assert sum(ran.values()) == CASES and len(ran) >= 8, ran
    assert not crashes, "\n".join(crashes)
