#!/usr/bin/env bash
# The fast-accelerator measurements, most important first, each capped so that partial
# results come back: bash benchmarks/gpu_fast.sh OUT [PART ...]. Parts: physics (the
# reacher's options, speed), xla (the same under XLA command-buffer flags), startup (the
# default command's start-up breakdown), tasks (arm1d_push and halfcheetah options),
# physics2 (the presets with the one-forward RK4), learn (a learner grid, LEARN_GRID), target
# (the default command, seeds 0-4 one at a time, cold), startup-flags (XLA compile settings).
set -uo pipefail
out=${1:?OUT folder}; shift
parts=${*:-physics xla startup tasks}
mkdir -p "$out"
py=${PYTHON:-python3}
fast="iterations=4,ls_iterations=8 iterations=2,ls_iterations=4 iterations=1,ls_iterations=4"
for part in $parts; do
  case $part in
    physics)
      timeout 200 $py -m benchmarks.physics --env reacher2d --no_parity --num_envs 1024 \
        --repeats 2 --out "$out/physics.json" ;;
    xla)
      for flags in "--xla_gpu_enable_command_buffer=" \
          "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1"; do
        XLA_FLAGS="$flags" timeout 100 $py -m benchmarks.physics --env reacher2d --no_parity \
          --num_envs 1024,4096 --repeats 2 --grid "" $fast --label="$flags" --out "$out/physics.json"
      done ;;
    startup)
      timeout 150 $py -m benchmarks.startup --env reacher2d --label default-cold \
        --out "$out/startup.json" ;;
    startup-flags)  # XLA settings that may trade compile time for speed (ms_per_iteration)
      for flags in "--xla_backend_optimization_level=0" "--xla_llvm_disable_expensive_passes=true"; do
        XLA_FLAGS="$flags" timeout 100 $py -m benchmarks.startup --env reacher2d \
          --label="$flags" --out "$out/startup.json"
      done ;;
    tasks)
      timeout 100 $py -m benchmarks.physics --env arm1d_push --no_parity --num_envs 1024 \
        --repeats 2 --out "$out/physics.json"
      timeout 80 $py -m benchmarks.physics --env halfcheetah --no_parity --num_envs 1024 \
        --repeats 2 --out "$out/physics.json" ;;
    physics2)  # the presets with the one-forward RK4 (envs.base.rk4_step)
      timeout 120 $py -m benchmarks.physics --env reacher2d --no_parity --num_envs 1024,4096 \
        --repeats 2 --grid default fast mjcf "iterations=6,ls_iterations=4" \
        --label rk4-rolled --out "$out/physics.json" ;;
    learn)  # iterations to solve per learner setting, SEEDS seeds in one program each
      seeds=${SEEDS:-3}
      while read -r name flags; do
        [ -z "$name" ] && continue
        timeout $((${LEARN_SECONDS:-110} + 30)) $py -m train.cli train --env reacher2d --seeds "$seeds" \
          --stop_when_solved true --max_seconds "${LEARN_SECONDS:-110}" --compile_cache off \
          --checkpoint_every 0 --quiet --out "/tmp/learn-$name" $flags > "/tmp/learn-$name.log" 2>&1
        tail -2 "/tmp/learn-$name.log"
        cp "/tmp/learn-$name/metrics.jsonl" "$out/learn-$name.jsonl"
      done <<< "${LEARN_GRID:-recipe
u4b16k --learner.updates_per_step 4 --learner.batch_size 16384
e4096 --num_envs 4096 --eval_every 2048000 --log_every 409600 --learner.buffer_capacity 4096000
u8b8k --learner.updates_per_step 8 --learner.batch_size 8192}" ;;
    target)  # the issue's protocol: seeds 0-4 one at a time, the recipe as it stands, each
      # from an empty compilation cache (JAX_COMPILATION_CACHE_DIR, which --compile_cache
      # auto takes); --stop_when_solved and --max_seconds only end the run after the
      # evaluation that solves, --checkpoint_every 0 keeps the big checkpoints out of it.
      for seed in ${TARGET_SEEDS:-0 1 2 3 4}; do
        rm -rf "/tmp/cache-$seed" "/tmp/target-$seed"; mkdir -p "/tmp/cache-$seed"
        JAX_COMPILATION_CACHE_DIR="/tmp/cache-$seed" timeout 160 $py -m train.cli train \
          --env reacher2d --seed "$seed" --stop_when_solved true --max_seconds 130 \
          --checkpoint_every 0 --quiet --out "/tmp/target-$seed" > "/tmp/target-$seed.log" 2>&1
        tail -1 "/tmp/target-$seed.log"
        cp "/tmp/target-$seed/metrics.jsonl" "$out/target-seed$seed.jsonl"
      done ;;
    *) echo "unknown part $part" >&2 ;;
  esac
done
