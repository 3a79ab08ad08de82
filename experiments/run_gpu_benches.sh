#!/usr/bin/env bash
# Runs the named benchmarks on a GPU host without network access (see README "GPU").
# Usage there: bash experiments/run_gpu_benches.sh OUTDIR "bench_vhip bench_qp ..." [SECONDS_EACH]
# Each benchmark writes OUTDIR/<benchmark>/<device>.json (+ .png), the layout of
# experiments/results/ (jaxloco.results_path), so OUTDIR's folders copy over it.
# Extra arguments for one benchmark: ARGS_<name>, e.g. ARGS_bench_robot="--budget-s 400".
# Installs the wheels carried in .whl/ (mujoco, mujoco-mjx, brax, ...) and then this checkout
# itself (a regular, non-editable install, built offline with the image's setuptools) into
# /tmp/site, so the benchmarks import jaxloco exactly as a user's installation would.
set -u
out=${1:?outdir}; names=${2:?names}; limit=${3:-150}
# .whlgl/ (glfw, PyOpenGL: rendering only) is kept apart from .whl/ so that runs which do not
# render need not upload it (experiments/gpu_stage_warp.sh stages warp-lang the same way).
for w in .whl .whlgl; do
    [ -d $w ] || continue
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
        --target /tmp/site $w/*.whl >/dev/null 2>&1 || { echo "wheel install failed ($w)"; exit 1; }
done
# /tmp/site may hold packages from an earlier run on the same host (see gpu_stage_warp.sh);
# --upgrade replaces the jaxloco an earlier run installed there. The build uses the setuptools
# of /tmp/site (from the wheel folder) when the host's own is older than pyproject asks.
export PYTHONPATH=/tmp/site
python3 -m pip install -q --no-index --no-deps --no-build-isolation --no-cache-dir --upgrade \
    --target /tmp/site . >/tmp/jaxloco-install.log 2>&1 \
    || { tail -20 /tmp/jaxloco-install.log; echo "jaxloco install failed"; exit 1; }
rm -rf build
[ -f experiments/gpu_stage_warp.sh ] && bash experiments/gpu_stage_warp.sh
export PYTHONUNBUFFERED=1 XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_triton_gemm_any=true"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
device=$(python3 -c "from jaxloco import device_slug; print(device_slug())" 2>/dev/null | tail -1)
[ -n "$device" ] || { echo "no jax device"; exit 1; }
for n in $names; do
    echo "=== $n (limit ${limit}s)"
    start=$(date +%s)
    extra_var="ARGS_$n"
    mkdir -p "$out/$n"
    # shellcheck disable=SC2086
    timeout "$limit" python3 "experiments/$n.py" --out "$out/$n/$device.json" ${!extra_var:-} 2>&1 \
        | grep -v -e "Failed to import warp" -e "^W0000" | tail -25
    echo "=== $n rc=${PIPESTATUS[0]} $(( $(date +%s) - start ))s"
done
