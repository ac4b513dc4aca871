#!/usr/bin/env bash
# One prepared check of the GPU path, for a lent CUDA machine (docs/performance.md).
#
#   scripts/device_check.sh [--device cuda|cpu] [--quick] [OUT_DIR]
#
# OUT_DIR defaults to $OUT (the device tool's result folder). The machine needs python with
# torch, numpy, scipy, matplotlib, tensorboard, tqdm, rich, onnx and onnxruntime; guide itself
# is installed --no-deps, and the few small wheels it needs beyond those (tyro and its
# dependencies) come from ./wheels, which the caller fills beforehand with
#   pip download --only-binary=:all: --dest wheels tyro
# No Warp and no MuJoCo: the env renders depth with the torch backend.
#
# Steps, each timed and logged, all figures into OUT_DIR/device_check.json:
#   1. install; 2. the cuda-marked tests (tests/test_device.py) on the device;
#   3. guide bench at N = 1024, 2048, 4096 (paper preset) + the GPU's bf16 / TF32 matmul rate;
#   4. a 4-minute paper-preset training run (checkpoint + TensorBoard events in OUT_DIR).
# --device cpu --quick is the dry run (tiny sizes, under 3 minutes on a 2-core CPU).
set -uo pipefail
cd "$(dirname "$0")/.."

DEVICE=cuda
QUICK=0
OUT_DIR="${OUT:-}"
while [ $# -gt 0 ]; do
  case "$1" in
    --device) DEVICE="$2"; shift 2 ;;
    --quick) QUICK=1; shift ;;
    -h|--help) sed -n 2,18p "$0"; exit 0 ;;
    *) OUT_DIR="$1"; shift ;;
  esac
done
if [ -z "$OUT_DIR" ]; then echo "device_check: give OUT_DIR or set \$OUT" >&2; exit 2; fi
mkdir -p "$OUT_DIR"
OUT_DIR="$(cd "$OUT_DIR" && pwd)"
LOG="$OUT_DIR/device_check.log"
PY="${PYTHON:-python3}"
[ -x .venv/bin/python ] && [ "$DEVICE" = cpu ] && PY=.venv/bin/python
: > "$LOG"

if [ "$QUICK" = 1 ]; then
  SIZES="16 32"; TRAIN_S=20; PRESET_TRAIN=smoke; BENCH_PRESET=smoke; REPEATS=1
else
  SIZES="1024 2048 4096"; TRAIN_S=240; PRESET_TRAIN=paper; BENCH_PRESET=paper; REPEATS=3
fi
STEPS_JSON="$OUT_DIR/steps.jsonl"
: > "$STEPS_JSON"

step() {  # step NAME CMD...: run, log, record status and duration
  local name="$1"; shift
  local t0=$SECONDS
  echo "=== $name: $*" | tee -a "$LOG"
  "$@" >> "$LOG" 2>&1
  local rc=$?
  local dt=$((SECONDS - t0))
  echo "=== $name: rc=$rc in ${dt}s" | tee -a "$LOG"
  echo "{\"step\": \"$name\", \"rc\": $rc, \"seconds\": $dt}" >> "$STEPS_JSON"
  return 0
}

install() {
  if [ -d wheels ] && ls wheels/*.whl >/dev/null 2>&1; then
    "$PY" -m pip install -q --no-index --find-links wheels tyro || return 1
  fi
  "$PY" -m pip install -q --no-deps --no-build-isolation -e . || return 1
  "$PY" -c "import guide, tyro; print('guide', guide.__version__)"
}

matmul_rates() {
  "$PY" - "$DEVICE" "$OUT_DIR/matmul.json" <<'EOF'
import json, sys, time
import torch
dev, out = sys.argv[1], sys.argv[2]
n = 8192 if dev.startswith("cuda") else 512
res = {}
for name, dtype, tf32 in (("fp32", torch.float32, False), ("tf32", torch.float32, True),
                          ("bf16", torch.bfloat16, False)):
    if dev.startswith("cuda"):
        torch.backends.cuda.matmul.allow_tf32 = tf32
    a = torch.randn(n, n, device=dev, dtype=dtype)
    b = torch.randn(n, n, device=dev, dtype=dtype)
    for _ in range(3):
        a @ b
    if dev.startswith("cuda"):
        torch.cuda.synchronize()
    reps = 20 if dev.startswith("cuda") else 3
    t0 = time.perf_counter()
    for _ in range(reps):
        a @ b
    if dev.startswith("cuda"):
        torch.cuda.synchronize()
    res[f"matmul_{name}_tflops"] = 2 * n**3 * reps / (time.perf_counter() - t0) / 1e12
res["device_name"] = torch.cuda.get_device_name() if dev.startswith("cuda") else "cpu"
json.dump(res, open(out, "w"), indent=2)
print(res)
EOF
}

train_run() {
  rm -rf "$OUT_DIR/runs"
  "$PY" -m guide.cli.main train --preset "$PRESET_TRAIN" --device "$DEVICE" \
    --out "$OUT_DIR/runs" --runner.run-name device --runner.iterations 1000000 \
    --runner.max-time-s "$TRAIN_S" --runner.save-interval 20 --runner.no-progress \
    --env.depth-backend torch
}

export GUIDE_TEST_DEVICE="$DEVICE"
export PYTHONPATH="$(pwd)/src${PYTHONPATH:+:$PYTHONPATH}"
step install install
step tests "$PY" -m pytest -q -p no:cacheprovider -m cuda tests/test_device.py
step matmul matmul_rates
step bench "$PY" -m guide.cli.main bench --device "$DEVICE" --preset "$BENCH_PRESET" \
  --sizes $SIZES --train-sizes $SIZES --actor-batches 1 2048 --repeats "$REPEATS" \
  --only env_steps_per_s depth_rays_per_s update_samples_per_s update_mfu train_samples_per_s iteration_s peak_memory_mb matmul_gflops \
  --json "$OUT_DIR/bench.json"
step train train_run

"$PY" - "$OUT_DIR" <<'EOF'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
summary = {"steps": [json.loads(l) for l in (out / "steps.jsonl").read_text().splitlines() if l]}
for name in ("matmul", "bench"):
    p = out / f"{name}.json"
    if p.is_file():
        summary[name] = json.loads(p.read_text())
ck = out / "runs" / "device" / "last.pt"
if ck.is_file():
    import torch
    c = torch.load(ck, map_location="cpu", weights_only=True)
    per_it = c["config"]["ppo"]["num_steps"] * c["meta"]["num_envs"]
    summary["train"] = {"iterations": c["iteration"], "elapsed_s": c.get("elapsed_s"),
                        "samples_per_s": c["iteration"] * per_it / max(c.get("elapsed_s") or 1, 1e-9),
                        "checkpoint": str(ck),
                        "tensorboard_files": len(list(ck.parent.glob("events.out.tfevents.*")))}
(out / "device_check.json").write_text(json.dumps(summary, indent=2, default=str))
print(json.dumps({s["step"]: s["rc"] for s in summary["steps"]}))
EOF
