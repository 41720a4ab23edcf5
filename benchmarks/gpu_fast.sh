#!/usr/bin/env bash
# The fast-accelerator measurements, most important first, each capped so that partial
# results come back: bash benchmarks/gpu_fast.sh OUT [PART ...]. Parts: physics (the
# reacher's options, speed), xla (the same under XLA command-buffer flags), startup (the
# default command's start-up breakdown), tasks (arm1d_push and halfcheetah options).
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
          --num_envs 1024,4096 --repeats 2 --grid "" $fast --label "$flags" --out "$out/physics.json"
      done ;;
    startup)
      timeout 150 $py -m benchmarks.startup --env reacher2d --label default-cold \
        --out "$out/startup.json" ;;
    tasks)
      timeout 100 $py -m benchmarks.physics --env arm1d_push --no_parity --num_envs 1024 \
        --repeats 2 --out "$out/physics.json"
      timeout 80 $py -m benchmarks.physics --env halfcheetah --no_parity --num_envs 1024 \
        --repeats 2 --out "$out/physics.json" ;;
    *) echo "unknown part $part" >&2 ;;
  esac
done
