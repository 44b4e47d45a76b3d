#!/bin/bash
# One GPU training run, data included: build scripts/train_default.sh's training set scaled by
# FACTOR with every core, fine-tune the shipped checkpoint on the GPU for MINUTES with a larger
# batch, and compare the result with the shipped checkpoint on unseen instances
# (scripts/eval_checkpoint.py). Made for a machine with one CUDA GPU, many cores and no network;
# it trains on the CPU where torch sees no GPU. How to run it and what it writes:
# docs/diffusion-model.md#one-gpu-run.
#
# Usage: [OUT=DIR] [WORK=DIR] [WORKERS=W] [BATCH=A] [EVAL_CASES=...] [EVAL_INSTANCES=K] [PY=python] [WHEELS=DIR]
#        scripts/train_gpu.sh [FACTOR [MINUTES]]            (defaults: FACTOR 10, MINUTES 8)
#        SMOKE=1 scripts/train_gpu.sh                       (a few instances, 20 steps, CPU: the
#                                                            script's own check, a few minutes)
#        LIST_DATA=1 scripts/train_gpu.sh                   (print the parsed training set:
#                                                            spec|count|seed|time limit|name)
# Writes to $OUT (default out/gpu-run): pdm-gpu.pt (EMA weights, no training state), eval.json
# (eval_checkpoint's rows, the shipped checkpoint first), data.json (each file's build
# summary), train.log, eval.log, run.json (the settings, device, times). Working files (the
# datasets, the resumable run file) go to $WORK (default $OUT/work; set WORK outside $OUT on a
# device machine so that only the small files come back).
set -euo pipefail
cd "$(dirname "$0")/.."
FACTOR=${1:-10}
MINUTES=${2:-8}
OUT=${OUT:-out/gpu-run}
WORK=${WORK:-$OUT/work}
if [ -z "${PY:-}" ]; then if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi; fi
# WHEELS=DIR: install the wheels there first (no index; for a machine without network whose
# Python lacks a dependency of the run, e.g. qdldl, which the default projection needs)
if [ -n "${WHEELS:-}" ]; then
  $PY -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/pdmsim-site "$WHEELS"/*.whl
  export PYTHONPATH=/tmp/pdmsim-site${PYTHONPATH:+:$PYTHONPATH}
fi
WORKERS=${WORKERS:-$(nproc)}
INIT=${INIT:-assets/checkpoints/pdm-default.pt}
EVAL_CASES=${EVAL_CASES:-obstacle-dense:4,narrow-corridor:4,circle-swap:8,agent-dense:16,wide:4}
EVAL_INSTANCES=${EVAL_INSTANCES:-8}
EVAL_TIME_LIMIT=${EVAL_TIME_LIMIT:-300}  # PDM's hard stop per plan [s]: a stop, not a budget
STEPS=${STEPS:-10000000}  # the minutes stop the run
if [ -n "${SMOKE:-}" ]; then
  COUNT_OVERRIDE=3 STEPS=20 MINUTES=5 DEVICE=cpu
  EVAL_CASES=${SMOKE_CASES:-obstacle-dense:4} EVAL_INSTANCES=1
fi
# 1. Data: the families, counts, seeds and time limits of train_default.sh's `build` lines
# (one list of the training set), counts times FACTOR; instance k of a seed is the same
# whatever the count, so the default set is the first part of each file.
mapfile -t SPECS < <(sed -n 's/^ *build \([a-z-]*:[0-9]*\) \([0-9]*\) \([0-9]*\) "\{0,1\}\([0-9]*\)"\{0,1\} \([a-z0-9]*\)$/\1|\2|\3|\4|\5/p' \
    scripts/train_default.sh)
[ ${#SPECS[@]} -gt 0 ] || { echo "train_gpu.sh: no 'build' lines found in scripts/train_default.sh" >&2; exit 2; }
if [ "${LIST_DATA:-}" ]; then printf '%s\n' "${SPECS[@]}"; exit 0; fi  # the parsed training set, nothing built
DEVICE=${DEVICE:-$($PY -c "import torch; print('cuda' if torch.cuda.is_available() else 'cpu')")}
# A larger batch where there is a GPU: the step costs about the same, the gradient is less noisy.
BATCH=${BATCH:-$([ "$DEVICE" = cuda ] && echo 1024 || echo 128)}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
mkdir -p "$OUT" "$WORK"
T0=$(date +%s)

FILES=()
for line in "${SPECS[@]}"; do
  IFS="|" read -r spec count seed limit name <<<"$line"
  count=${COUNT_OVERRIDE:-$((count * FACTOR))}
  echo "data: $spec --count $count --seed $seed ${limit:+--time-limit $limit} -> $WORK/$name.npz" >&2
  $PY -m pdmsim dataset "$spec" --count "$count" --seed "$seed" --workers "$WORKERS" ${limit:+--time-limit $limit} \
      --no-progress -o "$WORK/$name.npz" --summary "$WORK/$name.json" --force > /dev/null
  FILES+=("$WORK/$name.npz")
done
$PY - "$OUT/data.json" "${FILES[@]}" <<'EOF'
import json, sys
from pathlib import Path
from pdmsim.fileio import write_text_atomic
summaries = {Path(f).stem: json.loads(Path(f).with_suffix(".json").read_text()) for f in sys.argv[2:]}
write_text_atomic(Path(sys.argv[1]), json.dumps(summaries, indent=1) + "\n")
EOF
T1=$(date +%s)

# 2. Train: a fine-tune of the shipped weights (fresh optimizer and warm-up), then the EMA
# weights re-written without the training state.
RUN=$WORK/gpu-run.pt
rm -f "$RUN" "${RUN%.pt}.partial.pt"
$PY -m pdmsim train "${FILES[@]}" -o "$RUN" --init "$INIT" --device "$DEVICE" --agents-per-batch "$BATCH" \
    --steps "$STEPS" --minutes "$MINUTES" --threads "$([ "$DEVICE" = cuda ] && echo 4 || echo 1)" \
    --eval-every 500 --save-every 1000 --no-progress 2>&1 | tee "$OUT/train.log" >&2
DONE=$($PY -c "import torch,sys; print(torch.load(sys.argv[1], weights_only=True, map_location='cpu')['meta']['steps'])" "$RUN")
$PY -m pdmsim train "${FILES[@]}" -o "$OUT/pdm-gpu.pt" --resume "$RUN" --steps "$DONE" --weights-only \
    --device "$DEVICE" --no-progress >> "$OUT/train.log" 2>&1
T2=$(date +%s)

# 3. Evaluate against the shipped checkpoint: one process per case, side by side.
pids=()
IFS=, read -ra CASES <<<"$EVAL_CASES"
for c in "${CASES[@]}"; do
  OMP_NUM_THREADS=1 $PY scripts/eval_checkpoint.py "$INIT" "$OUT/pdm-gpu.pt" --cases "$c" \
      --instances "$EVAL_INSTANCES" --time-limit "$EVAL_TIME_LIMIT" --json "$WORK/eval-${c//:/-}.json" > "$WORK/eval-${c//:/-}.log" 2>&1 &
  pids+=($!)
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
cat "$WORK"/eval-*.log > "$OUT/eval.log"
[ $status -eq 0 ] || { echo "train_gpu.sh: an evaluation failed (see $OUT/eval.log)" >&2; exit 1; }
T3=$(date +%s)
$PY - "$OUT" "$WORK" "$EVAL_CASES" <<EOF
import json, sys
from pathlib import Path
from pdmsim.fileio import write_text_atomic
out, work, cases = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3].split(",")
rows = [r for c in cases for r in json.loads((work / f"eval-{c.replace(':', '-')}.json").read_text())]
write_text_atomic(out / "eval.json", json.dumps(rows, indent=1) + "\n")
import torch
meta = torch.load(out / "pdm-gpu.pt", weights_only=True, map_location="cpu")["meta"]
run = {"factor": $FACTOR, "minutes": $MINUTES, "device": "$DEVICE", "agents_per_batch": $BATCH,
       "workers": $WORKERS, "init": "$INIT", "steps": meta.get("steps"), "smoke": bool("${SMOKE:-}"),
       "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
       "seconds": {"data": $T1 - $T0, "train": $T2 - $T1, "eval": $T3 - $T2}}
write_text_atomic(out / "run.json", json.dumps(run, indent=1) + "\n")
print(json.dumps(run))
EOF
