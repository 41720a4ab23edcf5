#!/usr/bin/env bash
# Set up (scripts/setup.sh) and run the default test suite on the CPU. Extra arguments go to
# pytest: `bash scripts/test.sh -m integration` runs the end-to-end tier the default leaves out.
set -uo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh || exit 1
export JAX_PLATFORMS="${JAX_PLATFORMS:-cpu}"
.venv/bin/ruff check . || exit 1
.venv/bin/python -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder --durations=30 "$@"
rc=$?
if [ "$rc" -eq 5 ]; then echo "pytest collected no tests: failing" >&2; exit 1; fi
exit "$rc"
