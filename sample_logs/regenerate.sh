#!/usr/bin/env bash
# Regenerate the shipped sample logs (deterministic: same command, same bytes).
# Run from anywhere with collide installed:  bash sample_logs/regenerate.sh
set -euo pipefail
cd "$(dirname "$0")"
collide simulate link4-impact       --out hit-moving.mcap         --duration 2.5 --seed 0
collide simulate hit-at-rest        --out hit-at-rest.mcap        --duration 2.5 --seed 0
collide simulate orthogonal-force   --out orthogonal-force.mcap   --duration 2.5 --seed 0
collide simulate free-motion        --out free-motion.mcap        --duration 2.5 --seed 0
collide simulate flexible-realistic --out flexible-realistic.mcap --duration 2.5 --seed 0
collide simulate flexible-free      --out flexible-free.mcap      --duration 2.5 --seed 0
collide simulate link6-impact       --out hit-link6.mcap          --duration 2.5 --seed 0
