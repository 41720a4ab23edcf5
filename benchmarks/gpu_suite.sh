#!/usr/bin/env bash
# The whole GPU benchmark suite in one command:  bash benchmarks/gpu_suite.sh OUT_DIR
# writes OUT_DIR/<device>.json after every measurement and OUT_DIR/<device>-throughput.png.
# Time-to-solve (3 vmapped seeds, capped at SOLVE_SECONDS, default 400) trains first, alone
# on the device; while it trains the host traces and compiles the throughput and training
# programs, which are timed once it has finished; peers last.
set -euo pipefail
out=${1:?usage: bash benchmarks/gpu_suite.sh OUT_DIR}
cd "$(dirname "$0")/.."
python3 -m benchmarks.suite --profile gpu --out "$out" --solve_seconds "${SOLVE_SECONDS:-400}"
