#!/usr/bin/env bash
# The 3D benchmark on a single-GPU machine without network access, as one command of at
# most 8 minutes:
#
#     bash benchmarks/gpu_run.sh            # from the repository root
#
# 1. installs the CUDA build of jax (and whatever else) from the wheels placed beside this
#    script, in benchmarks/wheels/ (no index is contacted: pip --no-index); skipped when
#    that folder holds no wheel or PORISPH_SKIP_INSTALL=1;
# 2. runs the 3D hydrostatic column at three sizes up to about a million particles
#    (python -m porisph_jax.bench scene3d; ~2e4, ~1.5e5, ~1e6 particles, 20 steps each),
#    under a time limit that leaves the 8 minutes (PORISPH_BENCH_TIMEOUT, 420 s);
# 3. writes the records, the same fields as `porisph bench`, to
#    benchmarks/results/gpu_scene3d.json (rewritten after every size, so a run cut by
#    the limit keeps the sizes it finished).
#
# Environment: PYTHON (python3), PORISPH_BENCH_ARGS (extra arguments for scene3d, e.g.
# "--dx 0.04 --steps 2 --repeats 1" for the CPU test at tiny size), PORISPH_BENCH_OUT.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
py="${PYTHON:-python3}"
wheels="$here/wheels"
if [[ "${PORISPH_SKIP_INSTALL:-0}" != 1 ]] && compgen -G "$wheels/*.whl" >/dev/null; then
    "$py" -m pip install --quiet --no-index --find-links "$wheels" "$wheels"/*.whl
fi
out="${PORISPH_BENCH_OUT:-$root/benchmarks/results/gpu_scene3d.json}"
cd "$root"
"$py" -c 'import jax; print("jax", jax.__version__, jax.devices())'
# shellcheck disable=SC2086
PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}" timeout "${PORISPH_BENCH_TIMEOUT:-420}" \
    "$py" -m porisph_jax.bench scene3d --out "$out" ${PORISPH_BENCH_ARGS:-}
echo "gpu_run: records in $out"
