#!/usr/bin/env bash
# The GPU benchmarks of docs/BENCHMARKS.md in one self-contained device call.
#
#   bash experiments/bench/gpu_session.sh JOB [JOB ...]      (on the lent machine, repo root)
#
# Installs the small host wheels of `.gpu-wheels-min/` (osqp, clarabel, daqp, jaxtyping,
# wadler-lindig for Python 3.12; carry that folder) with --target into .gpu-site, then runs
# each JOB under its own time limit, writing its JSON and log under $OUT as it finishes, so a
# machine taken back mid-call still returns what was done. Jobs:
#   databased      issue 16: the double-integrator data-based policy batched, f64 and f32
#   qp_setup       issue 19: the MPC QP with the set-up inside the call, vectorised ladder
#                  (default on an accelerator) against --calibrate-batch 1, f32 B = 1e5
#   closed_loop    issue 19: closed_loop_batch.py on a GPU machine without --memory
#   ch7            issue 15: Chapter 7's batched safe policy and Q-function rebuild
#   ch8            issue 15: Chapter 8's batched tube LMPC step
#   ch6_it10, ch6_full, databased_f64: one job of ch6 / databased alone (a short call)
#   ch6_ratio      ch6_it10 without the one-by-one baselines (the engine against the host), with
#                  the engine's blocked_factor, inverse_factor and refine_iters=0 variants
#   ipm_forms      issue 14: the interior point's normal-matrix forms at B = 1024
#   ch6_inverse    the first of ch6_variants alone
#   ch6_blocked    the batched engine alone with IPMSettings(blocked_factor=True)
#   ipm_profile    issue 14: the batched interior point's device time by kernel (profiler)
#   ipm_parts      issue 14: an interior-point iteration's operations timed alone, B = 256, 1024
#   ch6_variants   the batched engine of ch6_it10 alone with IPMSettings(inverse_factor=True),
#                  with refine_iters=2 (the default until 2026-12-17, now 1) and with compact=True
#   warp_a         issue 19, first of two calls on one warm machine: keeps the first half of
#                  the MJX-Warp bundle (carry .gpu-warp-a) in /tmp/jlmpc-warp; see car_impls
#   car_impls      issue 19, the second call (carry .gpu-warp-b): joins the halves, unpacks
#                  warp-lang 1.18.0 (without warp-clang, CPU-only) and the MuJoCo / Brax wheels,
#                  then runs car_env_impls.py (MJX's jax vs warp implementations, B = 1e4, 1e5,
#                  in the same process). The bundle is
#                  116 MB, over the 64 MiB one call carries, hence the two calls (built here by
#                  experiments/bench/warp_bundle.sh)
#   ch6            issue 14: one iteration at iteration 10's data (carry .gpu-data: written by
#                  experiments/bench/ch6_iteration.py --save-data), jax vs 16 host processes
#                  vs serial OSQP; then the whole `jlmpc run ch6-exploration` (executor auto)
set -u
OUT=${OUT:-results/bench/gpu}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
python3 -m pip install -q --no-index --no-deps --no-compile --target .gpu-site .gpu-wheels-min/*.whl \
    || echo "wheel install failed"
export PYTHONPATH=$PWD/.gpu-site:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt" 2>&1
cat "$OUT/gpu.txt"
# what the lent machine has preinstalled (issue 19's MJX-Warp: warp-lang's wheel, 150 MB, is
# over the 64 MiB a call can carry, so only a preinstalled warp could run it)
python3 -m pip list 2>/dev/null | grep -i -E "^(jax|jaxlib|warp|mujoco|brax|numpy) " > "$OUT/env.txt"
python3 -c "import warp, mujoco_warp" >> "$OUT/env.txt" 2>&1 && echo "warp: importable" >> "$OUT/env.txt"
cat "$OUT/env.txt"

job() {  # job NAME LIMIT_S COMMAND...
    local name=$1 lim=$2; shift 2
    local t0=$SECONDS
    echo "== $name (limit ${lim}s)"
    timeout "$lim" "$@" > "$OUT/$name.log" 2>&1
    local rc=$?
    echo "rc=$rc after $((SECONDS - t0))s"
    tail -n 25 "$OUT/$name.log"
}

engine() {  # engine NAME FLAGS...: the batched engine alone at iteration 10's data (ch6_iteration)
    local name=$1; shift
    job "$name" 150 python3 -m experiments.bench.ch6_iteration --data .gpu-data/ch6_lifted.npz \
        --iteration 10 --no-host --skip-baselines "$@" --out "$OUT/$name.json"
}

for j in "$@"; do
    case $j in
    databased)
        job databased_f64 200 python3 -m experiments.bench.databased_step --no-racing \
            --batch 10000 100000 1000000 --out "$OUT/databased_f64.json"
        job databased_f32 120 python3 -m experiments.bench.databased_step --no-racing \
            --float32 --batch 100000 1000000 --out "$OUT/databased_f32.json" ;;
    qp_setup)
        job qp_f32_ladder 150 python3 -m experiments.bench.qp_batch --no-cpu-baselines \
            --batch-sizes 100000 --dtypes float32 --out "$OUT/qp_f32_ladder.json"
        job qp_f32_seq 150 python3 -m experiments.bench.qp_batch --no-cpu-baselines \
            --batch-sizes 100000 --dtypes float32 --calibrate-batch 1 --out "$OUT/qp_f32_seq.json" ;;
    closed_loop)
        job closed_loop 200 python3 -m experiments.bench.closed_loop_batch --no-cpu-baselines \
            --batch-sizes 1000,100000 --out "$OUT/closed_loop.json" ;;
    ch7)
        job ch7 200 python3 -m experiments.bench.ch7_step --states 100000 --repeats 3 \
            --out "$OUT/ch7_step.json" ;;
    ch8)
        job ch8 200 python3 -m experiments.bench.ch8_step --batch 1000 10000 --iterations 3 \
            --host-states 50 --repeats 3 --out "$OUT/ch8_step.json" ;;
    ch6)
        job ch6_it10 240 python3 -m experiments.bench.ch6_iteration --data .gpu-data/ch6_lifted.npz \
            --iteration 10 --host-workers 16 --baseline-loops 10 --out "$OUT/ch6_it10.json"
        job ch6_full 300 python3 -m experiments.cli run ch6-exploration --quiet \
            --out "$OUT/ch6-exploration" ;;
    ch6_it10)   # the one-iteration comparison alone (a short call)
        job ch6_it10 240 python3 -m experiments.bench.ch6_iteration --data .gpu-data/ch6_lifted.npz \
            --iteration 10 --host-workers 16 --baseline-loops 2 --out "$OUT/ch6_it10.json" ;;
    ch6_ratio)   # ch6_it10 without the one-by-one baselines: the engine against the host
        job ch6_ratio 240 python3 -m experiments.bench.ch6_iteration --data .gpu-data/ch6_lifted.npz \
            --iteration 10 --host-workers 16 --skip-baselines --engine-variants blocked inverse refine0 \
            --out "$OUT/ch6_ratio.json" ;;
    ipm_forms)   # the IPM's dense / pair-form / compacted normal matrix on the Chapter 6 LP
        job ipm_forms 200 python3 -m experiments.bench.ipm_forms --data .gpu-data/ch6_lifted.npz \
            --iteration 10 --batch-sizes 1024 --out "$OUT/ipm_forms.json" ;;
    ipm_parts)   # where an interior-point iteration's time goes (each operation kind alone)
        job ipm_parts 200 python3 -m experiments.bench.ipm_parts --data .gpu-data/ch6_lifted.npz \
            --iteration 10 --batch-sizes 256 1024 --out "$OUT/ipm_parts.json" ;;
    ipm_profile)   # the profiler's device time per kernel of the batched interior point
        job ipm_profile 240 python3 -m experiments.bench.ipm_profile --data .gpu-data/ch6_lifted.npz \
            --iteration 10 --batch-sizes 1024 --variants ${IPM_VARIANTS:-} \
            --out "$OUT/ipm_profile.json" ;;
    ch6_inverse)   # the batched engine alone with IPMSettings(inverse_factor=True)
        engine ch6_inverse --ipm-inverse ;;
    ch6_blocked)   # the batched engine alone with IPMSettings(blocked_factor=True)
        engine ch6_blocked --ipm-blocked ;;
    ch6_variants)   # the batched engine alone with the inverted factor / two refinement steps / compaction
        engine ch6_inverse --ipm-inverse
        engine ch6_refine2 --ipm-refine 2
        engine ch6_compact --ipm-compact ;;
    ch6_full)   # the whole `jlmpc run ch6-exploration` alone
        job ch6_full 400 python3 -m experiments.cli run ch6-exploration \
            --out "$OUT/ch6-exploration" ;;
    warp_a)
        mkdir -p /tmp/jlmpc-warp && cp .gpu-warp-a/bundle.part00 /tmp/jlmpc-warp/ \
            && ls -la /tmp/jlmpc-warp ;;
    car_impls)
        W=/tmp/jlmpc-warp
        if [ -f $W/bundle.part00 ] && [ -f .gpu-warp-b/bundle.part01 ]; then
            mkdir -p $W/bundle && cat $W/bundle.part00 .gpu-warp-b/bundle.part01 | xz -d \
                | tar -x -C $W/bundle && python3 -m pip install -q --no-index --no-deps \
                --no-compile --target $W/site $W/bundle/*.whl || echo "bundle install failed"
            PYTHONPATH=$W/bundle/site:$W/site:$PYTHONPATH job car_impls 300 python3 -m \
                experiments.bench.car_env_impls --batch-sizes 10000 100000 --repeats 2 \
                --out "$OUT/car_env_impls.json"
            grep -v -E "overflow|iterations limit|warn_overflow|^Module" "$OUT/car_impls.log" \
                | tail -n 20
        else
            echo "car_impls: the first half (job warp_a, an earlier call on this machine) is missing"
        fi ;;
    databased_f64)
        job databased_f64 150 python3 -m experiments.bench.databased_step --no-racing \
            --batch 10000 100000 1000000 --out "$OUT/databased_f64.json" ;;
    *) echo "unknown job $j" ;;
    esac
done
