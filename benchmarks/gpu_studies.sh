#!/usr/bin/env bash
# GPU studies, one per argument, in the order given:  bash benchmarks/gpu_studies.sh OUT STUDY...
#   table5.2   Experiment 2's soft mass limit per K (python -m benchmarks.affordance), OUT/table5.2;
#              it continues the training in $TABLE52_RUN (runs/table5.2) where that holds a
#              checkpoint, so with TABLE52_FLAGS="--max_seconds 480" it runs over several calls
#   lookahead  throughput of the lookahead tank next to the threshold tank at 4096 and 65536
#              envs (python -m benchmarks.throughput), OUT/lookahead
#   determinism  the reacher's recipe run twice plain and twice with --deterministic
#              (python -m benchmarks.determinism), OUT/determinism.json
#   cheetah    the NEB halfcheetah's env throughput at 4096 and 65536 envs beside the bare engine
#              (python -m benchmarks.throughput --env halfcheetah), OUT/cheetah/throughput.json
#   fig6.2     Experiment 3's early-stopping study (python -m benchmarks.early_stopping),
#              OUT/fig6.2
#   profile    learner grad-steps/s at batch 512/4096/32768 and where an iteration's time goes
#              (python -m benchmarks.iteration_profile), OUT/iteration-profile.json
#   ablation   the reacher's time-to-solve under learner settings, 5 seeds each
#              (python -m benchmarks.ablation; ABLATION_FLAGS="--only recipe,fast"), OUT/ablation
# Extra flags for a study come from its variable, e.g. TABLE52_FLAGS="--max_seconds 360".
set -euo pipefail
out=${1:?usage: bash benchmarks/gpu_studies.sh OUT STUDY...}
shift
cd "$(dirname "$0")/.."
for study in "$@"; do
  echo "== $study ($(date -u +%T))"
  case "$study" in
    table5.2)
      mkdir -p "$out/table5.2"
      run=${TABLE52_RUN:-runs/table5.2}
      # Partial results survive a cut-off: the run's metrics are copied out as they grow.
      (while sleep 15; do cp "$run/metrics.jsonl" "$out/table5.2/" 2>/dev/null || true; done) &
      copier=$!
      python3 -m benchmarks.affordance --out "$out/table5.2" --run_dir "$run" --resume \
        ${TABLE52_FLAGS:-} 2>&1 | tr '\r' '\n' | grep --line-buffered -v '^ *[0-9]*%|' || true
      kill $copier
      ;;
    lookahead)
      mkdir -p "$out/lookahead"
      python3 -m benchmarks.throughput --num_envs 4096,65536 --steps 50 \
        --variants neb_augmented,neb_lookahead --out "$out/lookahead/throughput.json" \
        ${LOOKAHEAD_FLAGS:-} 2>&1 | tail -40
      ;;
    determinism)
      python3 -m benchmarks.determinism --out "$out/determinism.json" ${DETERMINISM_FLAGS:-}
      ;;
    cheetah)
      mkdir -p "$out/cheetah"
      python3 -m benchmarks.throughput --env halfcheetah --num_envs 4096,65536 --steps 50 \
        --out "$out/cheetah/throughput.json" ${CHEETAH_FLAGS:-} 2>&1 | tail -40
      ;;
    fig6.2)
      python3 -m benchmarks.early_stopping --out "$out/fig6.2" ${FIG62_FLAGS:-}
      ;;
    profile)
      python3 -m benchmarks.iteration_profile --out "$out/iteration-profile.json" ${PROFILE_FLAGS:-}
      ;;
    ablation)
      python3 -m benchmarks.ablation --out "$out/ablation" ${ABLATION_FLAGS:-}
      ;;
    *) echo "unknown study $study" >&2; exit 2 ;;
  esac
done
