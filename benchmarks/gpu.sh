#!/usr/bin/env bash
# Run the clx benchmark on a CUDA GPU in one call, from a fresh machine:
#
#     bash benchmarks/gpu.sh                 # full benchmark -> benchmarks/gpu/RESULTS.md, results.json, scaling.png
#     bash benchmarks/gpu.sh --quick         # smoke test
#     bash benchmarks/gpu.sh --sizes 1,256,4096,16384,65536 --shard-sizes 16384,65536
#
# It makes a virtual environment (.venv-gpu, or $CLX_GPU_VENV), installs clx with its dev extras
# and jax[cuda12] from the package registry (version $CLX_JAX_VERSION, default the one the CPU
# figures were measured with), prints the card, then runs `python -m benchmarks.bench` with the
# GPU as device 0 (the vmap rows) and every visible GPU for the sharded rows. The scipy baseline
# and the numba+scipy peers still run on the host CPU. The clx rows use the default solver
# ("auto": IMEXKenCarp "kencarp5" for these laws); the solver section (every solver, Rodas5 among
# them, and the stiff cases) and the --alt-sizes rows (--alt-solvers, default Tsit5 and Rodas5) run
# beside it in the same run. Arguments are passed to benchmarks/bench.py.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
VENV=${CLX_GPU_VENV:-.venv-gpu}
JAX_VERSION=${CLX_JAX_VERSION:-0.10.2}
OUT=${CLX_GPU_OUT:-benchmarks/gpu}

if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet -e '.[dev,bench]' "jax[cuda12]==${JAX_VERSION}"

if command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
fi
"$VENV/bin/python" - <<'EOF'
import jax
devs = jax.devices()
print("jax", jax.__version__, "backend", jax.default_backend(), "devices", devs)
print("device 0:", devs[0].device_kind)
if jax.default_backend() != "gpu":
    raise SystemExit("no CUDA device visible to jax: check the driver / CUDA_VISIBLE_DEVICES")
EOF

mkdir -p "$OUT"
# No forced host devices (CLX_BENCH_DEVICES=1): the accelerators are the devices.
CLX_BENCH_DEVICES=1 XLA_PYTHON_CLIENT_PREALLOCATE=false \
    "$VENV/bin/python" -m benchmarks.bench --out "$OUT" "$@"
echo "results in $OUT/RESULTS.md"
