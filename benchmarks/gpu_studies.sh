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
#   fig6.2-parallel  the same study and its env-count check, one process per setting, all side
#              by side on the device (early_stopping --side_by_side: latency-bound programs
#              that leave most of it idle), each stopped at $FIG62_SECONDS (540) s; the
#              parts, in $FIG62_PARTS (runs/fig6.2-parts, kept on the machine), are joined
#              into OUT/fig6.2 and OUT/fig6.2-envcount (FIG62_COUNT_FLAGS: the check's flags),
#              which get only the joined file, its plot and the parts' logs in one
#              output.txt, so that few files are left to copy off the machine
#   profile    learner grad-steps/s at batch 512/4096/32768 and where an iteration's time goes
#              (python -m benchmarks.iteration_profile), OUT/iteration-profile.json
#   ablation   the reacher's time-to-solve under learner settings, 5 seeds each
#              (python -m benchmarks.ablation; ABLATION_FLAGS="--only recipe,fast"), OUT/ablation
#   reproduce  nebjax reproduce $REPRODUCE_FLAGS (e.g. "--only table5.2 --max_seconds 480"), its
#              report in $REPRODUCE_OUT (runs/reproduce-report) and its trainings in
#              $REPRODUCE_WORK (runs/reproduce), both kept on the machine between calls;
#              OUT/reproduce.tgz (the report folder, the trainings' metrics and configs and
#              Fig. 6.2's progress) is rewritten every 20 s, so that a cut-off call still
#              returns what it had; OUT/reproduce-timing.json then projects each training's
#              whole time from its rows (python -m benchmarks.reproduce_timing)
# Extra flags for a study come from its variable, e.g. TABLE52_FLAGS="--max_seconds 360".
set -euo pipefail
out=${1:?usage: bash benchmarks/gpu_studies.sh OUT STUDY...}
shift
cd "$(dirname "$0")/.."
# JAX's compilation cache beside the runs, which the machine keeps between calls (its home
# folder may not be): a training resumed in a later call loads its programs, not compiles them.
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$PWD/runs/jax-cache}
mkdir -p "$JAX_COMPILATION_CACHE_DIR"
echo "compilation cache: $JAX_COMPILATION_CACHE_DIR ($(ls "$JAX_COMPILATION_CACHE_DIR" | wc -l) entries)"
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
    fig6.2-parallel)
      count_flags=${FIG62_COUNT_FLAGS:---num_envs 100,10 --total_steps 50000 --buffer 5000 --eval_every 5000}
      parts=${FIG62_PARTS:-runs/fig6.2-parts}
      export XLA_PYTHON_CLIENT_MEM_FRACTION=${FIG62_MEM:-0.15}  # five parts share the GPU
      pids=()
      for study_dir in fig6.2 fig6.2-envcount; do
        flags=${FIG62_FLAGS:-}
        [ "$study_dir" = fig6.2-envcount ] && flags=$count_flags
        only=tank,no_tank,cost_only
        [ "$study_dir" = fig6.2-envcount ] && only=tank,no_tank
        rm -rf "${parts:?}/$study_dir"
        mkdir -p "$out/$study_dir"
        # shellcheck disable=SC2086
        python3 -m benchmarks.early_stopping --side_by_side --only "$only" --out "$out/$study_dir" \
          --parts "$parts/$study_dir" --part_seconds "${FIG62_SECONDS:-540}" $flags &
        pids+=($!)
      done
      wait "${pids[@]}" || true
      unset XLA_PYTHON_CLIENT_MEM_FRACTION
      for study_dir in fig6.2 fig6.2-envcount; do
        for f in "$parts/$study_dir"/*/output.txt; do
          echo "== $(basename "$(dirname "$f")")"
          cat "$f"
        done > "$out/$study_dir/output.txt"
      done
      ;;
    profile)
      python3 -m benchmarks.iteration_profile --out "$out/iteration-profile.json" ${PROFILE_FLAGS:-}
      ;;
    ablation)
      python3 -m benchmarks.ablation --out "$out/ablation" ${ABLATION_FLAGS:-}
      ;;
    reproduce)
      report=${REPRODUCE_OUT:-runs/reproduce-report}
      work=${REPRODUCE_WORK:-runs/reproduce}
      mkdir -p "$report" "$work" "$out"
      snapshot() {
        # shellcheck disable=SC2046
        # (Fig. 6.2's stopped trainings keep their rows in progress.json files)
        tar czf "$out/reproduce.tgz.part" "$report" $(find "$work" \( -name metrics.jsonl \
          -o -name progress.json -o -name config.json \) 2>/dev/null) 2>/dev/null \
          && mv "$out/reproduce.tgz.part" "$out/reproduce.tgz"
      }
      (while sleep 20; do snapshot || true; done) &
      copier=$!
      # shellcheck disable=SC2086
      python3 -m benchmarks.cli reproduce --out "$report" --work "$work" ${REPRODUCE_FLAGS:-} 2>&1 \
        | tr '\r' '\n' | grep --line-buffered -v '^ *[0-9]*%|' || true
      kill $copier
      snapshot || true
      # Each training's whole time, projected from its rows so far (benchmarks.reproduce_timing)
      python3 -m benchmarks.reproduce_timing "$work" --out "$out/reproduce-timing.json" \
        --card "$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1)" \
        --note "nebjax reproduce ${REPRODUCE_FLAGS:-}" || true
      ;;
    *) echo "unknown study $study" >&2; exit 2 ;;
  esac
done
