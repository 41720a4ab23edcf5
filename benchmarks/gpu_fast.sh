#!/usr/bin/env bash
# The fast-accelerator measurements, most important first, each capped so that partial
# results come back: bash benchmarks/gpu_fast.sh OUT [PART ...]. Parts: loop (the solver's
# outer loop traced as MJX's while_loop or as fixed passes, per task and in the chunk), cmdbuf
# (the chunk under XLA command-buffer and loop-unrolling flags, CMDBUF_GRID), physics (the
# reacher's options, speed), xla (the same under XLA command-buffer flags), startup (the
# default command's start-up breakdown), tasks (arm1d_push and halfcheetah options),
# physics2 (the presets with the one-forward RK4), learn (a learner grid, LEARN_GRID), target
# (the default command, seeds 0-4 one at a time, cold), startup-flags (XLA compile settings),
# compile (XLA's phase timers for the chunk's compile, then compile settings), passes
# (XLA's per-pass times for each program), flags (the default command, short, per XLA_FLAGS),
# seeds8 (the default command with --seeds 8, cold), warm (its first row cold, then twice
# warm, benchmarks/warm_start.py),
# putmodel (mjx.put_model's cost, benchmarks/put_model.py), imports (python -X importtime),
# overlap (the backend started beside the imports, benchmarks/backend_overlap.py), split
# (the chunk's compile against its halves', benchmarks/split_compile.py), cachewrite (the
# chunk's executable written into the compilation cache, benchmarks/cache_write.py), variants
# (cold starts with the cache off, on without executable writes, and on; VARIANTS also takes
# xlacaches and noxla). SEEDS8_FLAGS adds
# flags to seeds8 (a candidate, e.g. --learner.matmul_precision BF16_BF16_F32) and SEEDS8_NAME names
# its summary.
set -uo pipefail
out=${1:?OUT folder}; shift
parts=${*:-physics xla startup tasks}
mkdir -p "$out"
py=${PYTHON:-python3}
fast="iterations=4,ls_iterations=8 iterations=2,ls_iterations=4 iterations=1,ls_iterations=4"
for part in $parts; do
  case $part in
    loop)  # the constraint solver's outer loop: MJX's while_loop against fixed masked passes
      # (envs.base.MjxEnv.solver_loop), the bare step per task, then the reacher's chunk
      timeout 150 $py -m benchmarks.physics --env reacher2d --no_parity --num_envs 1024,4096 \
        --repeats 3 --grid default fast --solver_loop while,fixed --out "$out/solver-loop.json"
      timeout 60 $py -m benchmarks.physics --env halfcheetah --no_parity --num_envs 1024 \
        --repeats 3 --grid default --solver_loop while,fixed --out "$out/solver-loop.json"
      timeout 90 $py -m benchmarks.physics --env arm1d_push --no_parity --num_envs 1024 \
        --repeats 2 --grid default --solver_loop while,fixed --out "$out/solver-loop.json"
      for loop in while fixed; do
        timeout 90 $py -m benchmarks.split_compile --mode chunk --env reacher2d \
          --solver_loop $loop --out "$out/split-compile.json"
      done ;;
    cmdbuf)  # the reacher's chunk (fixed solver passes: every loop of known length) under
      # XLA's command buffers (CUDA graphs) with loops captured, and with loop unrolling
      while read -r flags; do
        [ "$flags" = "-" ] && flags=""
        XLA_FLAGS="$flags" timeout 90 $py -m benchmarks.split_compile --mode chunk --env reacher2d \
          --out "$out/split-compile.json" 2>&1 | grep ms_per || echo "failed: $flags"
      done <<< "${CMDBUF_GRID:--
--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL
--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1
--xla_gpu_enable_command_buffer=
--xla_gpu_enable_while_loop_unrolling=WHILE_LOOP_UNROLLING_AUTO_UNROLL
-}" ;;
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
    compile)  # where the chunk's XLA compile goes (XLA's own phase timers), then XLA
      # settings that may shorten it; each a cold start-up breakdown with ms_per_iteration
      TF_CPP_MIN_LOG_LEVEL=0 TF_CPP_VMODULE=gpu_compiler=1,nvptx_compiler=1 timeout 150 \
        $py -m benchmarks.startup --env reacher2d --label recipe-cold-timers \
        --out "$out/startup.json" > /tmp/timers.log 2>&1
      grep -E "^[a-z_]+: [0-9.]+ s" /tmp/timers.log
      grep -iE "time|took" /tmp/timers.log | grep -v "^[a-z_]*: " | cut -c1-300 | head -400 \
        > "$out/compile-timers.txt"
      for flags in "--xla_llvm_disable_expensive_passes=true" \
          "--xla_backend_optimization_level=0"; do
        echo "== $flags"
        XLA_FLAGS="$flags" timeout 120 $py -m benchmarks.startup --env reacher2d \
          --label="$flags" --out "$out/startup.json" 2>&1 | grep -E "^[a-z_]+: [0-9.]+ s|rror"
      done ;;
    passes)  # XLA's per-pass timers for each program's compile (benchmarks/xla_passes.py)
      TF_CPP_MIN_LOG_LEVEL=0 TF_CPP_VMODULE=hlo_pass_pipeline=1,gpu_compiler=1,nvptx_compiler=1 \
        timeout 150 $py -m benchmarks.startup --env reacher2d --label recipe-cold-passes \
        --out "$out/startup.json" > /tmp/passes.log 2>&1
      grep -E "^[a-z_]+: [0-9.]+ s" /tmp/passes.log
      $py -m benchmarks.xla_passes /tmp/passes.log --out "$out/xla-passes.json" ;;
    flags)  # the default command, short (1.024M steps, two evaluations), per XLA_FLAGS value
      # of FLAG_GRID (one per line; "-" for none), each from an empty compilation cache:
      # its startup.json and the per-chunk seconds go to flags.jsonl
      while read -r flags; do
        [ -z "$flags" ] && continue
        [ "$flags" = "-" ] && flags=""
        rm -rf /tmp/cache-flags /tmp/flags-run; mkdir -p /tmp/cache-flags
        XLA_FLAGS="$flags" JAX_COMPILATION_CACHE_DIR=/tmp/cache-flags timeout 120 $py -m train.cli \
          train --env reacher2d --total_steps 1024000 --checkpoint_every 0 --quiet \
          --out /tmp/flags-run > /tmp/flags-run.log 2>&1
        $py - "$flags" >> "$out/flags.jsonl" <<'PY'
import json, sys
rec = {"xla_flags": sys.argv[1]}
try:
    rec["startup"] = json.load(open("/tmp/flags-run/startup.json"))
    rows = [json.loads(x) for x in open("/tmp/flags-run/metrics.jsonl")]
    rec["chunk_seconds"] = [round(r["chunk_seconds"], 3) for r in rows]
    rec["eval_seconds"] = [round(r["eval_wall_time"] - r["wall_time"], 3) for r in rows if "eval_wall_time" in r]
    rec["eval_success"] = [r["eval/success_rate"] for r in rows if "eval/success_rate" in r]
except Exception as e:  # a flag XLA refuses: the log's tail says why
    rec["error"] = repr(e) + " " + open("/tmp/flags-run.log").read()[-400:]
print(json.dumps(rec))
PY
        tail -1 "$out/flags.jsonl" | cut -c1-600
      done <<< "${FLAG_GRID:--
--xla_gpu_enable_triton_gemm=false
--xla_gpu_autotune_level=1
--xla_gpu_enable_triton_gemm=false --xla_gpu_autotune_level=1}" ;;
    cli-profile)  # where the command's time goes before its trainer exists (cProfile)
      timeout 60 $py - > "$out/cli-profile.txt" 2>&1 <<'PY'
import cProfile, pstats, time
import train
import train.cli as cli
import train.loop as loop
print("imports", time.time() - train.PROCESS_START)
def stop(self, *args, **kwargs):  # the trainer exists: nothing is traced or compiled
    print("trainer_built", time.time() - train.PROCESS_START)
    raise SystemExit(0)
loop.Trainer.compile_programs = stop
pr = cProfile.Profile()
pr.enable()
try:
    cli.main(["train", "--env", "reacher2d", "--out", "/tmp/cli-profile", "--overwrite", "--quiet"])
except SystemExit:
    pass
pr.disable()
pstats.Stats(pr).sort_stats("cumulative").print_stats(40)
PY
      head -60 "$out/cli-profile.txt" | cut -c1-160 ;;
    startup-flags)  # XLA settings that may trade compile time for speed (ms_per_iteration)
      for flags in "--xla_backend_optimization_level=0" "--xla_llvm_disable_expensive_passes=true"; do
        XLA_FLAGS="$flags" timeout 100 $py -m benchmarks.startup --env reacher2d \
          --label="$flags" --out "$out/startup.json"
      done ;;
    tasks)  # arm1d_push's and halfcheetah's settings within their budgets on the 2-core CPU
      # (benchmarks/results/physics-cpu-2core/), each in its own process so that each row lands
      for setting in default "iterations=8,ls_iterations=8,tolerance=1e-4" \
          "iterations=8,ls_iterations=8,disable=warmstart"; do
        timeout 60 $py -m benchmarks.physics --env arm1d_push --no_parity --num_envs 1024 \
          --repeats 2 --grid "$setting" --out "$out/physics.json"
      done
      for setting in mjcf default "iterations=4,ls_iterations=2" \
          "iterations=4,ls_iterations=4,disable=warmstart" "iterations=6,ls_iterations=8"; do
        timeout 45 $py -m benchmarks.physics --env halfcheetah --no_parity --num_envs 1024,4096 \
          --repeats 2 --grid "$setting" --out "$out/physics.json"
      done ;;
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
      # TARGET_FLAGS adds flags to every run (a candidate), TARGET_NAME names its summary.
      name=${TARGET_NAME:-target}
      for seed in ${TARGET_SEEDS:-0 1 2 3 4}; do
        run="/tmp/$name-$seed"
        rm -rf "/tmp/cache-$seed" "$run"; mkdir -p "/tmp/cache-$seed"
        # shellcheck disable=SC2086
        JAX_COMPILATION_CACHE_DIR="/tmp/cache-$seed" timeout 160 $py -m train.cli train \
          --env reacher2d --seed "$seed" --stop_when_solved true --max_seconds 130 \
          --checkpoint_every 0 --quiet --out "$run" ${TARGET_FLAGS:-} > "$run.log" 2>&1
        tail -1 "$run.log"
        mkdir -p "/tmp/$name-runs"
        cp "$run/metrics.jsonl" "/tmp/$name-runs/target-seed$seed.jsonl"
        cp "$run/startup.json" "/tmp/$name-runs/target-seed$seed-startup.json"
        # One file for every seed so far (a device call returns only a few files).
        $py -m benchmarks.target_summary "/tmp/$name-runs" --out "$out/$name.json" \
          --flags "${TARGET_FLAGS:-}" --card "$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1)" > /dev/null
      done ;;
    seeds8)  # nebjax train --env reacher2d --seeds 8, cold, until all eight pass the rule
      rm -rf /tmp/cache-seeds8 /tmp/seeds8; mkdir -p /tmp/cache-seeds8
      cmd="--env reacher2d --seeds 8 --stop_when_solved true --max_seconds ${SEEDS8_SECONDS:-200} --checkpoint_every 0 ${SEEDS8_FLAGS:-}"
      # shellcheck disable=SC2086
      JAX_COMPILATION_CACHE_DIR=/tmp/cache-seeds8 timeout $((${SEEDS8_SECONDS:-200} + 40)) \
        $py -m train.cli train $cmd --quiet --out /tmp/seeds8 > /tmp/seeds8.log 2>&1
      tail -2 /tmp/seeds8.log
      $py -m benchmarks.target_summary --seeds_run /tmp/seeds8 --out "$out/${SEEDS8_NAME:-seeds8}.json" \
        --flags "$cmd" --card "$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1)" ;;
    warm)  # the default command, short, WARM_RUNS (3) times on one compilation cache: cold,
      # then warm (stored programs need flatbuffers installed, else every run traces);
      # WARM_FLAGS="--alternate_early" WARM_RUNS=5: warm runs with and without the early read
      # shellcheck disable=SC2086
      timeout 300 $py -m benchmarks.warm_start --out "$out/warm-start.json" --runs "${WARM_RUNS:-3}" ${WARM_FLAGS:-} \
        --label "default command, short" -- --env reacher2d --total_steps 409600 \
        --checkpoint_every 0 ;;
    imports)  # what each import costs on this host (python -X importtime), slowest last
      $py -X importtime -c "import train.cli" 2> /tmp/importtime.txt
      sort -t'|' -k2 -n /tmp/importtime.txt | tail -40 > "$out/imports.txt"
      tail -12 "$out/imports.txt" ;;
    overlap)  # JAX's backend started in a thread beside the imports, against after them
      timeout 150 $py -m benchmarks.backend_overlap --repeats 3 --out "$out/backend-overlap.json" ;;
    split)  # the chunk's compile against its two halves' (collect, learn) side by side;
      # SPLIT_MODES="chunk" times the chunk alone
      for mode in ${SPLIT_MODES:-chunk halves}; do
        timeout 150 $py -m benchmarks.split_compile --mode $mode --env reacher2d --out "$out/split-compile.json"
      done ;;
    cachewrite)  # what writing the chunk's executable into the compilation cache costs, with
      # zlib (JAX's fallback) and zstd (benchmarks/cache_write.py)
      timeout 150 $py -m benchmarks.cache_write --env reacher2d --out "$out/cache-write.json" ;;
    variants)  # the default command, short, cold: cache off, on without executable writes, on;
      # xlacaches: on, with JAX's XLA caches all enabled (the kernel cache, which also splits
      # XLA's LLVM module across threads); noxla: on,
      # with none of XLA's caches (no per-fusion autotuning results written)
      for v in ${VARIANTS:-off nowrite on off nowrite on}; do
        rm -rf /tmp/cache-v /tmp/run-v; mkdir -p /tmp/cache-v
        # Each variant is the cache on (JAX's defaults) with what it changes.
        flags="--compile_cache /tmp/cache-v"; min=""; caches=xla_gpu_per_fusion_autotune_cache_dir
        case $v in
          off) flags="--compile_cache off" ;;
          nowrite) min=1000 ;;
          xlacaches) caches=all ;;
          noxla) caches=none ;;
          on) ;;
          *) echo "unknown variant $v (off nowrite on xlacaches noxla)" >&2; continue ;;
        esac
        # shellcheck disable=SC2086
        JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES=$caches \
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=${min:-1} timeout 90 $py -m train.cli train \
          --env reacher2d --total_steps 204800 --checkpoint_every 0 --quiet --out /tmp/run-v \
          $flags > /tmp/run-v.log 2>&1 || tail -5 /tmp/run-v.log >&2
        # A failed run leaves no startup.json: its row says so, with the log's end.
        $py -c "
import json, os, sys
d = {'error': open('/tmp/run-v.log').read()[-400:]}
if os.path.exists('/tmp/run-v/startup.json'):
    d = json.load(open('/tmp/run-v/startup.json'))
d['variant'] = sys.argv[1]
print(json.dumps(d))" "$v" | tee -a "$out/compile-variants.jsonl"
      done ;;
    putmodel)  # what mjx.put_model costs on the accelerator, and cheaper ways to the same model
      timeout 120 $py -m benchmarks.put_model | tee "$out/put-model.json" ;;
    *) echo "unknown part $part" >&2 ;;
  esac
done
