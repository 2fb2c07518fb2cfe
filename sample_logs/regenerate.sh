#!/usr/bin/env bash
# Regenerate the shipped sample logs:   bash sample_logs/regenerate.sh
# Check them against a fresh build:     bash sample_logs/regenerate.sh --check
# Run from anywhere with collide installed (and its python on PATH for --check).
#
# Deterministic: the same numpy / pinocchio build gives the same bytes (the mcap writer, its
# chunk size and zstd are fixed; the log clock starts at 2026-01-01T00:00:00Z). Another build
# may round a few floating-point operations differently (numpy's u**3, the ABA): the arrays then
# agree to ~1e-10 but the chunks' bytes and CRCs do not. --check rebuilds into a temporary
# folder and reports, per file, byte-identical or the largest difference per signal (exit 1
# beyond 1e-9).
set -euo pipefail
cd "$(dirname "$0")"
out=.
if [ "${1:-}" = "--check" ]; then
    out=$(mktemp -d)
    trap 'rm -rf "$out"' EXIT
fi
sim() { collide simulate "$1" --out "$out/$2" --duration 2.5 --seed 0 $([ "$out" = . ] || echo -q); }
sim link4-impact       hit-moving.mcap
sim hit-at-rest        hit-at-rest.mcap
sim orthogonal-force   orthogonal-force.mcap
sim free-motion        free-motion.mcap
sim flexible-realistic flexible-realistic.mcap
sim flexible-free      flexible-free.mcap
sim link6-impact       hit-link6.mcap
[ "$out" = . ] && exit 0
python - "$out" <<'PY'
import filecmp, sys
from pathlib import Path

import numpy as np

from collide.io.read import read_log

fresh, bad = Path(sys.argv[1]), 0
for new in sorted(fresh.glob("*.mcap")):
    old = Path(new.name)
    if filecmp.cmp(old, new, shallow=False):
        print(f"{old}: byte-identical")
        continue
    a, b = read_log(old), read_log(new)
    diff = {k: float(np.abs(np.asarray(a[k]) - np.asarray(b[k])).max()) for k in a.signals}
    if a.ground_truth is not None and b.ground_truth is not None:
        diff["tau_ext"] = float(np.abs(a.ground_truth.tau_ext - b.ground_truth.tau_ext).max())
    worst = max(diff.values())
    bad += worst > 1e-9 or not np.array_equal(a.t_ns, b.t_ns)
    print(f"{old}: not byte-identical; max |difference| " + ", ".join(f"{k} {v:.1e}" for k, v in diff.items()))
sys.exit(1 if bad else 0)
PY
