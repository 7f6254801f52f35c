#!/usr/bin/env bash
# The one command of a GPU session (tools/gpu/README.md): checks the PyTorch port on the
# device against PyTorch on the CPU, continues training from a model folder for $MINUTES,
# and leaves under $OUT: model/{config.json,model.safetensors} (EMA weights, f32, the engine's
# format), losses.csv, valid.csv, summary.json, parity.json, train_log.txt.
#
# Run tool call: command "bash tools/gpu/run_on_device.sh", carry ["gpu_pack"], timeout_s 600.
# Settings by environment (e.g. "MINUTES=7 LR=3e-4 bash tools/gpu/run_on_device.sh"):
#   MINUTES (8)  BATCH (128)  LR (4e-4)  WARMUP (200)  INIT (gpu_pack/init if present, else
#   assets/models/bench)  PACK (gpu_pack/bench_pack.npz)  VALID (gpu_pack/bench_valid.npz)
#   DEVICE (cuda; cpu for a dry run)  NPROC (processes: the GPU count)  EXTRA (more train.py flags, e.g. "--compile" or "--dtype f16")
set -uo pipefail
cd "$(dirname "$0")/../.."
export PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/gpu_out}
mkdir -p "$OUT"
MINUTES=${MINUTES:-8}
BATCH=${BATCH:-128}
LR=${LR:-4e-4}
WARMUP=${WARMUP:-200}
PACK=${PACK:-gpu_pack/bench_pack.npz}
VALID=${VALID:-gpu_pack/bench_valid.npz}
if [ -z "${INIT:-}" ]; then
  if [ -f gpu_pack/init/config.json ]; then INIT=gpu_pack/init; else INIT=assets/models/bench; fi
fi
DEVICE=${DEVICE:-cuda}  # "cpu" only for a dry run off the device
EXTRA=${EXTRA:-}
T0=$(date +%s)

echo "== device"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
python3 -c "import lzma" || echo "WARNING: no lzma module: rebuild the packs with pack_data.py --compression deflate"
python3 -c "import torch, numpy, safetensors; print('torch', torch.__version__, 'cuda', torch.version.cuda, 'gpu', torch.cuda.is_available(), 'numpy', numpy.__version__, 'safetensors', safetensors.__version__)" || exit 1
if [ ! -f "$PACK" ]; then
  echo "missing $PACK: create gpu_pack/ in the repo root (tools/gpu/README.md) and carry it"; exit 2
fi
ls -la gpu_pack/ || true

echo "== parity: $DEVICE f32 vs PyTorch CPU (CPU vs Rust is checked before the session)"
python3 tools/gpu/parity.py "$INIT" --vs-cpu --device "$DEVICE" --json "$OUT/parity.json" \
  || echo "WARNING: parity on the device failed (training continues; see parity.json)"

echo "== train: init $INIT, $MINUTES min, batch $BATCH, lr $LR"
VALID_ARGS=()
if [ -f "$VALID" ]; then VALID_ARGS=(--valid "$VALID"); fi
# One process per GPU (data-parallel, NCCL) when the machine has several; BATCH is per process.
NPROC=${NPROC:-$(nvidia-smi -L 2>/dev/null | wc -l)}
LAUNCH=(python3)
if [ "${NPROC:-0}" -gt 1 ]; then
  LAUNCH=(python3 -m torch.distributed.run --standalone "--nproc_per_node=$NPROC")
  echo "data-parallel: $NPROC processes, $BATCH shapes each"
fi
"${LAUNCH[@]}" tools/gpu/train.py --pack "$PACK" "${VALID_ARGS[@]}" --init "$INIT" --out "$OUT" \
  --device "$DEVICE" --minutes "$MINUTES" --batch "$BATCH" --lr "$LR" --warmup "$WARMUP" \
  --log-every 50 --valid-every 2000 $EXTRA 2>&1 | tee "$OUT/train_log.txt"
rc=${PIPESTATUS[0]}

echo "== result (rc $rc, $(( $(date +%s) - T0 )) s in all)"
cat "$OUT/summary.json" 2>/dev/null || true
ls -la "$OUT" "$OUT/model" 2>/dev/null || true
exit "$rc"
