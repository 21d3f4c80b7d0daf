#!/usr/bin/env bash
# The 3D benchmarks on a single-GPU machine without network access, as one command of at
# most 8 minutes:
#
#     bash benchmarks/gpu_run.sh            # from the repository root
#
# 1. installs the CUDA build of jax (and whatever else) from the wheels placed beside this
#    script, in benchmarks/wheels/ (no index is contacted: pip --no-index); skipped when
#    that folder holds no wheel or PORISPH_SKIP_INSTALL=1;
# 2. runs the 3D caisson, Case 1 at d = 10 mm across the full 0.62 m channel (681,136
#    fluid + 204,492 wall particles, 2.68 M porous markers), float32: build, compile, a
#    warm-up chunk and 4 timed chunks of 10 steps (benchmarks/scale_3d.py), recording the
#    step time, CG iterations, rebuilds, the device's peak memory (memory_stats
#    'peak_bytes_in_use'), XLA's memory analysis and the projected wall time of 2.5 s of
#    flow, into benchmarks/results/gpu_caisson3d.json (rewritten after every stage: a run
#    cut by its limit keeps the chunks it finished); limit PORISPH_CAISSON3D_TIMEOUT, 270 s;
# 3. runs the 3D hydrostatic column at three sizes up to about a million particles
#    (python -m porisph_jax.bench scene3d; ~2e4, ~1.5e5, ~1e6 particles, 20 steps each) in
#    the time left, into benchmarks/results/gpu_scene3d.json (rewritten after every size,
#    so a run cut by the limit keeps the sizes it finished).
#
# The whole script keeps within PORISPH_GPU_BUDGET seconds from its start (460: the
# 8 minutes less a margin); each part's limit is cut to what is left of it. A part
# stopped by its limit is reported and the script goes on; it fails only where a part
# fails otherwise.
#
# JAX may take up to XLA_PYTHON_CLIENT_MEM_FRACTION of the GPU's memory (0.9 here unless
# set; JAX's own default is 0.75): benchmarks/results/scale_3d_cpu.json estimates 47 GiB
# for the float32 caisson at d = 10 mm from XLA's memory analysis on the CPU.
#
# Environment: PYTHON (python3); PORISPH_CAISSON3D_ARGS (extra arguments for
# scale_3d.py, after the defaults, e.g. "--dx 0.04 --width 0.2 --steps 1 --repeats 1"
# for the CPU test at tiny size), PORISPH_CAISSON3D_OUT; PORISPH_BENCH_ARGS (extra
# arguments for scene3d, e.g. "--dx 0.04 --steps 2 --repeats 1"), PORISPH_BENCH_OUT,
# PORISPH_BENCH_TIMEOUT (a cap on scene3d's limit).
set -euo pipefail
start=$SECONDS
budget="${PORISPH_GPU_BUDGET:-460}"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
py="${PYTHON:-python3}"
wheels="$here/wheels"
if [[ "${PORISPH_SKIP_INSTALL:-0}" != 1 ]] && compgen -G "$wheels/*.whl" >/dev/null; then
    "$py" -m pip install --quiet --no-index --find-links "$wheels" "$wheels"/*.whl
fi
cd "$root"
export PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}"
export XLA_PYTHON_CLIENT_MEM_FRACTION="${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.9}"
"$py" -c 'import jax; print("jax", jax.__version__, jax.devices())'

left() {  # seconds left of the budget, at most $1, at least 1
    local t=$((budget - (SECONDS - start)))
    ((t > $1)) && t=$1
    ((t < 1)) && t=1
    echo "$t"
}
status=0
part() {  # part NAME LIMIT COMMAND...: run under the limit; a timeout is reported, not fatal
    local name=$1 limit=$2 rc=0
    shift 2
    timeout "$limit" "$@" || rc=$?
    if ((rc == 124)); then
        echo "gpu_run: $name stopped at its limit of $limit s (records kept)"
    elif ((rc != 0)); then
        echo "gpu_run: $name failed (exit $rc)"
        status=$rc
    fi
}

caisson_out="${PORISPH_CAISSON3D_OUT:-$root/benchmarks/results/gpu_caisson3d.json}"
# shellcheck disable=SC2086
part "3D caisson" "$(left "${PORISPH_CAISSON3D_TIMEOUT:-270}")" \
    "$py" benchmarks/scale_3d.py --dx 0.01 --width 0.62 --dtype float32 --steps 10 \
    --repeats 4 --no-2d --json "$caisson_out" \
    --note "benchmarks/gpu_run.sh: the 3D Case 1 at d = 10 mm across 0.62 m, float32" \
    ${PORISPH_CAISSON3D_ARGS:-}
echo "gpu_run: 3D caisson records in $caisson_out"

out="${PORISPH_BENCH_OUT:-$root/benchmarks/results/gpu_scene3d.json}"
# shellcheck disable=SC2086
part "scene3d" "$(left "${PORISPH_BENCH_TIMEOUT:-420}")" \
    "$py" -m porisph_jax.bench scene3d --out "$out" ${PORISPH_BENCH_ARGS:-}
echo "gpu_run: scene3d records in $out"
echo "gpu_run: $((SECONDS - start)) s"
exit "$status"
