#!/usr/bin/env bash
# Set up (scripts/setup.sh) and train DDPG on the default env (reacher2d) with its recipe.
# Extra flags pass through, e.g. `bash scripts/train.sh --num_envs 256 --out runs/r1`.
# For an NVIDIA GPU, first: .venv/bin/pip install "jax[cuda12]==$(.venv/bin/python -c 'import jax; print(jax.__version__)')"
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/nebjax train --env reacher2d "$@"
