#!/usr/bin/env bash
# The whole GPU benchmark suite in one command, within about 9 minutes on one H100/H200:
#   bash benchmarks/gpu_suite.sh OUT_DIR
# writes OUT_DIR/<device>.json after every measurement and OUT_DIR/<device>-throughput.png.
# BUDGET (seconds, default 530) caps the run: time-to-solve gets what the other sections leave.
set -euo pipefail
out=${1:?usage: bash benchmarks/gpu_suite.sh OUT_DIR}
cd "$(dirname "$0")/.."
python3 -m benchmarks.suite --profile gpu --out "$out" --budget_seconds "${BUDGET:-530}" \
  --sections throughput,training,peers,solve
