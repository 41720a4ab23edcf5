#!/usr/bin/env bash
# The whole GPU benchmark suite in one command:  bash benchmarks/gpu_suite.sh OUT_DIR
# writes OUT_DIR/<device>.json after every measurement and OUT_DIR/<device>-throughput.png.
# Two stages: env throughput, training throughput and peers (575 s on one H100, measured
# before training programs were compiled concurrently and small sizes ran fewer steps), then
# time-to-solve of 3 vmapped seeds, capped at SOLVE_SECONDS (default 480). That is about
# 18 minutes in all, over the 9 minutes aimed for: README's Benchmarks section says why.
set -euo pipefail
out=${1:?usage: bash benchmarks/gpu_suite.sh OUT_DIR}
cap=${SOLVE_SECONDS:-480}
cd "$(dirname "$0")/.."
python3 -m benchmarks.suite --profile gpu --out "$out" --sections throughput,training,peers
python3 -m benchmarks.suite --profile gpu --out "$out" --sections solve --update \
  --solve_seconds "$cap" --budget_seconds "$((cap + 60))"
