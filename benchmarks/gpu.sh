#!/usr/bin/env bash
# GPU check of curriculum-parkour (see docs/gpu.md). Self-contained: needs no network.
#
#   bash benchmarks/gpu.sh            # on a GPU machine: < 8 min on one H100
#   bash benchmarks/gpu.sh --smoke    # every step at tiny sizes, on a CPU (~2-4 min, 2 cores)
#
# Steps: (1) print the machine (nvidia-smi, python); (2) find or build a Python environment:
# reuse one that already imports everything, else make a venv over the given interpreter's
# packages (the GPU image's jax + CUDA) and install the wheels carried in $WHEELS and the
# project, offline (--no-index); (3) print jax's devices; (4) benchmarks/gpu_bench.py ->
# $OUT/gpu_bench.jsonl; (5) a short paper-preset training with `parkour train` (timeout).
#
# Environment (all optional):
#   OUT            results (default ./gpu_out): gpu_bench.jsonl gpu_bench.log train.log
#                  train_metrics.jsonl train_config.json env.txt (6 files: the device tool
#                  returns at most 8, so the run directory itself stays under $WORK)
#   WHEELS         folder of wheels to install offline (default ./wheels; docs/gpu.md says
#                  how to fill it); optional when the interpreter already has jax with a GPU
#   PYTHON         interpreter to build on (default: python3)
#   WORK           scratch (default /tmp/parkour-gpu): venv, run directory, JAX compile cache
#   BENCH_TIMEOUT  seconds for gpu_bench.py (default 330; smoke 900)
#   TRAIN_TIMEOUT  seconds for the training (default 120; smoke 600)
#   TRAIN_ITERS    paper-preset iterations of the training (default 3 = 1.44M env steps)
#   BENCH_ARGS     extra gpu_bench.py arguments, e.g. "--rollout" or "--envs 8000"
#   ALLOW_CPU=1    run the full sizes even when jax sees no GPU
#   REBUILD=1      rebuild $WORK/venv from $PYTHON + $WHEELS even if a usable Python exists
set -uo pipefail

usage() { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; }

SMOKE=0
for arg in "$@"; do
  case "$arg" in
    --smoke) SMOKE=1 ;;
    -h | --help) usage; exit 0 ;;
    *) echo "gpu.sh: unknown argument '$arg' (use --smoke or --help)" >&2; exit 2 ;;
  esac
done

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT" || exit 2
OUT="${OUT:-$ROOT/gpu_out}"
WHEELS="${WHEELS:-$ROOT/wheels}"
WORK="${WORK:-/tmp/parkour-gpu}"
PY="${PYTHON:-python3}"
VENV="$WORK/venv"
TRAIN_ITERS="${TRAIN_ITERS:-3}"
BENCH_ARGS="${BENCH_ARGS:-}"
if [ "$SMOKE" = 1 ]; then
  BENCH_TIMEOUT="${BENCH_TIMEOUT:-900}"
  TRAIN_TIMEOUT="${TRAIN_TIMEOUT:-600}"
  export JAX_PLATFORMS="${JAX_PLATFORMS:-cpu}"
else
  BENCH_TIMEOUT="${BENCH_TIMEOUT:-330}"
  TRAIN_TIMEOUT="${TRAIN_TIMEOUT:-120}"
fi
mkdir -p "$OUT" "$WORK"
export PYTHONUNBUFFERED=1
T0=$(date +%s)

say() { echo "== [$(($(date +%s) - T0)) s] $*"; }

# ---------------------------------------------------------------- 1. the machine
{
  say "machine"
  date -u
  uname -a
  if command -v nvidia-smi > /dev/null 2>&1; then
    nvidia-smi
  else
    echo "nvidia-smi: not found"
  fi
  echo "python: $(command -v "$PY") ($("$PY" --version 2>&1))"
} 2>&1 | tee "$OUT/env.txt"

# ---------------------------------------------------------------- 2. the Python environment
MODULES="jax mujoco mujoco.mjx flax optax orbax.checkpoint tyro tensorboardX rich matplotlib parkour"

has_all() {  # has_all PYTHON: does it import everything the check needs?
  "$1" - "$MODULES" > /dev/null 2>&1 << 'EOF'
import importlib
import sys

for name in sys.argv[1].split():
    importlib.import_module(name)
EOF
}

has_wheels() { compgen -G "$WHEELS/*.whl" > /dev/null; }

PYBIN=""
[ "${REBUILD:-0}" = 1 ] && ! has_wheels && { echo "gpu.sh: REBUILD=1 needs wheels" >&2; exit 3; }
[ "${REBUILD:-0}" = 1 ] || for cand in "$VENV/bin/python" "${VIRTUAL_ENV:+$VIRTUAL_ENV/bin/python}" "$ROOT/.venv/bin/python" "$PY"; do
  [ -n "$cand" ] || continue
  if [ -x "$cand" ] || command -v "$cand" > /dev/null 2>&1; then
    if has_all "$cand"; then PYBIN="$cand"; break; fi
  fi
done

if [ -z "$PYBIN" ] && ! has_wheels; then
  # No wheels: go on only if $PY has every dependency (then the project runs from src/).
  if PYTHONPATH="$ROOT/src${PYTHONPATH:+:$PYTHONPATH}" has_all "$PY"; then
    say "no wheels in $WHEELS; $PY has the dependencies: using the source tree"
    export PYTHONPATH="$ROOT/src${PYTHONPATH:+:$PYTHONPATH}"
    PYBIN="$PY"
  else
    echo "gpu.sh: no wheels in $WHEELS and no interpreter that imports: $MODULES" >&2
    echo "gpu.sh: fill $WHEELS as docs/gpu.md says (pip download ... -d wheels)" >&2
    exit 3
  fi
fi

if [ -z "$PYBIN" ]; then
  say "building $VENV over $PY"
  rm -rf "$VENV"
  if "$PY" -m venv --system-site-packages "$VENV"; then
    PIP=("$VENV/bin/python" -m pip)
  elif rm -rf "$VENV" && "$PY" -m venv --system-site-packages --without-pip "$VENV"; then
    PIP=("$PY" -m pip --python "$VENV/bin/python")  # no ensurepip: drive it from outside
  else
    echo "gpu.sh: '$PY -m venv' failed" >&2
    exit 3
  fi
  # A venv made from inside another venv (the GPU image keeps jax + CUDA in one) does not see
  # that venv's packages: add its site-packages after the new venv's own with a .pth file.
  site_dir="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
  "$PY" -c 'import site, sys; print("\n".join(site.getsitepackages()) if sys.prefix != sys.base_prefix else "")' \
    > "$site_dir/_gpu_sh_base_env.pth"
  say "installing $(find "$WHEELS" -maxdepth 1 -name '*.whl' | wc -l) wheels from $WHEELS (offline)"
  # --no-deps: the carried set is meant to be complete, and the image's jax may be newer than
  # the project's pin; `pip check` below lists whatever does not match.
  "${PIP[@]}" install -q --no-index --no-deps --no-compile --find-links "$WHEELS" \
    "$WHEELS"/*.whl || { echo "gpu.sh: installing the wheels failed" >&2; exit 3; }
  if ! "${PIP[@]}" install -q --no-index --no-deps --no-build-isolation \
    --find-links "$WHEELS" -e "$ROOT"; then
    echo "gpu.sh: installing the project failed; using the source tree ($ROOT/src) instead" >&2
    echo "$ROOT/src" > "$site_dir/_gpu_sh_project.pth"
  fi
  "${PIP[@]}" check || echo "gpu.sh: (pip check above is informational)"
  PYBIN="$VENV/bin/python"
  if ! has_all "$PYBIN"; then
    echo "gpu.sh: $PYBIN still cannot import all of: $MODULES" >&2
    "$PYBIN" -c "import parkour, mujoco.mjx, jax" >&2
    exit 3
  fi
fi
say "python environment: $PYBIN"
{
  echo "python environment: $PYBIN"
  "$PYBIN" -m pip list 2> /dev/null | grep -i -E \
    '^(jax|jaxlib|jax-cuda|mujoco|warp|flax|optax|orbax|numpy|tyro|tensorboardx|curriculum)' || true
} 2>&1 | tee -a "$OUT/env.txt"

# ---------------------------------------------------------------- 3. the device, XLA flags
export JAX_COMPILATION_CACHE_DIR="${JAX_COMPILATION_CACHE_DIR:-$WORK/jax_cache}"
if [ "$SMOKE" = 1 ] && [ -z "${XLA_FLAGS+x}" ]; then
  # tiny sizes only test the plumbing: compile fast (MJX programs take ~2x less on a CPU)
  export XLA_FLAGS="--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
fi
if [ "$SMOKE" = 0 ] && [ -z "${XLA_FLAGS+x}" ]; then
  # MJX's recommended GPU flag; dropped if this jaxlib's XLA does not know it.
  if XLA_FLAGS="--xla_gpu_triton_gemm_any=true" "$PYBIN" -c "import jax; jax.devices()" \
    > /dev/null 2>&1; then
    export XLA_FLAGS="--xla_gpu_triton_gemm_any=true"
  fi
fi
say "jax devices (XLA_FLAGS='${XLA_FLAGS:-}')"
BACKEND="$("$PYBIN" -c 'import jax; print(jax.default_backend())' 2> /dev/null | tail -n 1)"
"$PYBIN" -c 'import jax; print("jax", jax.__version__, jax.devices())' 2>&1 | tee -a "$OUT/env.txt"
if [ "$SMOKE" = 0 ] && [ "$BACKEND" != "gpu" ] && [ "${ALLOW_CPU:-0}" != 1 ]; then
  echo "gpu.sh: jax's backend is '$BACKEND', not gpu; use --smoke on a CPU (or ALLOW_CPU=1)" >&2
  exit 4
fi

# ---------------------------------------------------------------- 4. benchmarks
SMOKE_FLAG=""
[ "$SMOKE" = 1 ] && SMOKE_FLAG="--smoke"
rm -f "$OUT/gpu_bench.jsonl"
say "gpu_bench.py $SMOKE_FLAG $BENCH_ARGS (timeout ${BENCH_TIMEOUT} s)"
# shellcheck disable=SC2086  # BENCH_ARGS is a list of words
timeout -k 15 "$BENCH_TIMEOUT" "$PYBIN" benchmarks/gpu_bench.py $SMOKE_FLAG \
  --out "$OUT/gpu_bench.jsonl" $BENCH_ARGS 2>&1 | tee "$OUT/gpu_bench.log"
BENCH_RC=${PIPESTATUS[0]}
say "gpu_bench.py exit code $BENCH_RC"

# ---------------------------------------------------------------- 5. short paper-preset training
if [ "$SMOKE" = 1 ]; then
  SIZE=(--ppo.num-envs 8 --ppo.unroll-length 4 --ppo.num-minibatches 2
    --ppo.num-updates-per-batch 2)
  BATCH=32
else
  SIZE=()
  BATCH=480000
fi
RUN_DIR="$WORK/runs/gpu-paper"
say "parkour train --preset paper, $TRAIN_ITERS iterations (timeout ${TRAIN_TIMEOUT} s)"
timeout -k 15 "$TRAIN_TIMEOUT" "$PYBIN" -m parkour.cli train --preset paper "${SIZE[@]}" \
  --ppo.total-env-steps $((TRAIN_ITERS * BATCH)) --ppo.checkpoint-every 0 \
  --run-name gpu-paper --runs-dir "$WORK/runs" --overwrite --no-progress 2>&1 \
  | tee "$OUT/train.log"
TRAIN_RC=${PIPESTATUS[0]}
cp -f "$RUN_DIR/metrics.jsonl" "$OUT/train_metrics.jsonl" 2> /dev/null || true
cp -f "$RUN_DIR/config.json" "$OUT/train_config.json" 2> /dev/null || true
say "parkour train exit code $TRAIN_RC"

# ---------------------------------------------------------------- summary
"$PYBIN" - "$OUT/gpu_bench.jsonl" "$OUT/train_metrics.jsonl" << 'EOF'
import json
import sys

bench, metrics = sys.argv[1], sys.argv[2]
try:
    rows = [json.loads(line) for line in open(bench)]
except OSError:
    rows = []
for r in rows:
    note = r.get("error") or r.get("skipped") or ""
    value = r["value"]
    shown = f"{value:,.0f}" if isinstance(value, (int, float)) else "-"
    print(f"{r['bench']:>12} {str(r['backend']):>5} {str(r['num_envs']):>6} "
          f"{shown:>14} {r['units']:<12} {r['device']} {note[:80]}")
try:
    sps = [json.loads(line)["perf/sps"] for line in open(metrics)]
    print(f"parkour train perf/sps per iteration: {[round(s) for s in sps]}")
except OSError:
    print("parkour train: no metrics.jsonl")
EOF
say "done: results in $OUT"
[ "$BENCH_RC" = 0 ] && [ "$TRAIN_RC" = 0 ]
